"""The lateral controller flown in the simulator: network, loop, Dutch-roll fit, figure.

:func:`lateral_hook` closes :class:`~aero_sysid.control.lateral_control.LateralController` around
:func:`~aero_sysid.sim.flight.simulate` through its ``controller`` hook, with derivatives from a
:data:`~aero_sysid.studies.closed_loop.DerivativeSource` (the simulator's truth, or a network
through :func:`~aero_sysid.studies.closed_loop.model_derivatives`). :func:`lateral_network`
trains the network on the shipped ``lateral_noisy`` flight over the lateral axis set, as the
lateral study samples it. :func:`dutch_roll_mode` measures the Dutch roll of a flight from its
free response and :func:`plot_rudder_doublet` draws rudder-doublet responses side by side;
:func:`lateral_proof` flies the :data:`RUDDER_DOUBLET` open loop and closed on the truth and on
the network, and returns the Dutch roll each flew.

Run it with (about a minute; the figure ``lateral_closed_loop.png`` goes to ``out/``)::

    python -c "from aero_sysid.studies.lateral_closed_loop import main; main()"
"""

from dataclasses import dataclass, replace
import io
from pathlib import Path
from typing import Mapping, Optional, Union

from matplotlib.figure import Figure
import numpy as np

from aero_sysid.atomic_file import atomic_write_bytes
from aero_sysid.control.lateral_control import LateralControlConfig, LateralController
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.messages import frames
from aero_sysid.sampling.sampler import sample_bag
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim.aircraft import ANGULAR_VELOCITY, CONTROL_POSITION, CONTROL_RATE, QUATERNION
from aero_sysid.sim.flight import Controller, FlightRecord, MeasuredState, simulate, STEP
from aero_sysid.studies.closed_loop import (
    DerivativeSource,
    model_derivatives,
    simulator_actuator,
    truth_derivatives,
)
from aero_sysid.studies.lateral_study import LATERAL_QUICK

AILERON, RUDDER = 1, 2      # columns of the control arrays (elevator, aileron, rudder, throttle)
# A small, quick network (seconds): one member, 400 epochs, keeping the best validation epoch.
NETWORK_TRAINING = replace(LATERAL_QUICK.training, hidden=(16, 16), ensemble=1, max_epochs=400,
                           seed=0)
RATE = 50.0                 # Hz, controller rate
# A 0.03 rad (1.7°) rudder doublet of 2 × 0.3 s from trim, then 4 s of free response; the
# Dutch roll (about 5 rad/s, 1.2 s period) is fitted over FREE, after the doublet ends (2.1 s).
RUDDER_DOUBLET = ('trim:duration=1.5',
                  'doublet:axis=rudder,amplitude=0.03,pulse=0.3,delay=0,settle=4')
FREE = (2.3, 2.0)
# The targets: the roll mode at 25 ms (open loop 33 ms) and a Dutch-roll damping of 0.6
# (open loop 0.41).
TARGET = LateralControlConfig(roll_time_constant=0.025, dutch_roll_damping=0.6,
                              actuator=simulator_actuator(RATE))


def lateral_network(bag: Union[str, Path], vehicle: Vehicle,
                    training: TrainingConfig = NETWORK_TRAINING) -> AeroModel:
    """A network over the lateral axis set fitted to the flight in ``bag`` (e.g. lateral_noisy).

    Raises:
        BagError: the bag is missing or unreadable.
    """
    samples = sample_bag(bag, vehicle, LATERAL_QUICK.sampler)
    model, _ = fit_model(samples, training)
    return model


def lateral_hook(controller: LateralController, vehicle: Vehicle,
                 derivatives: Optional[DerivativeSource]) -> Controller:
    """A :func:`~aero_sysid.sim.flight.simulate` controller: derivatives in, aileron/rudder out.

    At every tick the source's estimate, if any, goes to
    :meth:`LateralController.update_derivatives` stamped with the tick time; the command uses the
    gyro p and r, the measured airspeed and α and the density at the measured altitude.
    ``derivatives`` None: none ever arrive (the controller stays on its fallback gains).
    """
    def hook(t: float, m: MeasuredState) -> dict[str, float]:
        estimate = None if derivatives is None else derivatives(t, m)
        if estimate is not None:
            controller.update_derivatives(estimate[0], t, estimate[1], estimate[2])
        return controller.command(t, float(m.angular_velocity[0]), float(m.angular_velocity[2]),
                                  m.airspeed, float(vehicle.density(m.altitude)), m.alpha)
    return hook


def dutch_roll_mode(record: FlightRecord, start: float, duration: float, *,
                    period: float = 0.02,
                    band: tuple[float, float] = (1.0, 12.0)) -> tuple[float, float]:
    """Natural frequency (rad/s) and damping ratio of the Dutch roll, from the free response.

    As :func:`~aero_sysid.studies.closed_loop.short_period_mode` over the lateral state: body v,
    p, r, roll and yaw angle, aileron and rudder positions, rates and commands (deviations from
    trim) sampled every ``period`` s over ``[start, start + duration]`` s; the Dutch roll is the
    oscillatory mode within ``band`` (rad/s) whose eigenvector has the largest (v/V) share.

    Raises:
        ValueError: no oscillatory mode in ``band``.
    """
    phi, _, psi = frames.euler_from_attitude(
        frames.quaternion_to_matrix(record.states[:, QUATERNION]))
    trim = record.trim
    surfaces = [AILERON, RUDDER]
    x = np.column_stack([
        record.states[:, 4] - trim.state[4], record.states[:, ANGULAR_VELOCITY][:, 0],
        record.states[:, ANGULAR_VELOCITY][:, 2], phi, np.unwrap(psi) - psi[0],
        record.states[:, CONTROL_POSITION][:, surfaces] - trim.controls[surfaces],
        record.states[:, CONTROL_RATE][:, surfaces],
        record.commands[:, surfaces] - trim.controls[surfaces]])
    stride = int(round(period / STEP))
    window = x[int(round(start / STEP)):int(round((start + duration) / STEP)) + 1:stride]
    scale = np.maximum(np.abs(window).max(axis=0), 1e-12)       # a well-conditioned fit
    window = window / scale
    phi_map = np.linalg.lstsq(window[:-1], window[1:], rcond=None)[0].T
    values, vectors = np.linalg.eig(phi_map)
    with np.errstate(divide='ignore', invalid='ignore'):   # a zero eigenvalue: no mode
        modes = np.log(values.astype(complex)) / (stride * STEP)
        side = np.nan_to_num(np.abs(vectors[0]) / np.linalg.norm(vectors[:5], axis=0))
    pairs = [i for i, m in enumerate(modes)
             if np.isfinite(m) and m.imag > 1e-6 and band[0] <= abs(m) <= band[1]]
    if not pairs:
        raise ValueError(f'no oscillatory mode between {band[0]:g} and {band[1]:g} rad/s in '
                         f'[{start:g}, {start + duration:g}] s')
    mode = modes[max(pairs, key=lambda i: side[i])]
    return float(abs(mode)), float(-mode.real / abs(mode))


def plot_rudder_doublet(records: Mapping[str, FlightRecord], path: Union[str, Path], *,
                        title: str = 'Rudder doublet: yaw rate, sideslip, roll rate, rudder'
                        ) -> None:
    """Write a PNG of r, p (deg/s), β (deg) and rudder (deg) against time, one line per record.

    ``records`` maps a legend label (e.g. 'open loop', 'network derivatives') to a flight.

    Raises:
        OSError: ``path`` cannot be written.
    """
    fig = Figure(figsize=(8.0, 8.5), dpi=110)
    axes = fig.subplots(4, 1, sharex=True)
    for label, record in records.items():
        rates = np.degrees(record.states[:, ANGULAR_VELOCITY])
        beta = np.degrees(np.arcsin(np.clip(record.states[:, 4] / np.linalg.norm(
            record.states[:, 3:6], axis=1), -1.0, 1.0)))
        rudder = np.degrees(record.states[:, CONTROL_POSITION][:, RUDDER]
                            - record.trim.controls[RUDDER])
        for ax, y in zip(axes, (rates[:, 2], beta, rates[:, 0], rudder)):
            ax.plot(record.time, y, lw=1.2, label=label)
    for ax, ylabel in zip(axes, ('r (deg/s)', 'β (deg)', 'p (deg/s)', 'δr - δr_trim (deg)')):
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=10)
    axes[0].legend(fontsize=8)
    axes[3].set_xlabel('time (s)')
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png')
    atomic_write_bytes(path, buf.getvalue())


@dataclass(frozen=True)
class Flown:
    """One rudder doublet: its flight, the Dutch roll fitted over :data:`FREE` (rad/s, ratio).

    ``designed``: the Dutch-roll damping the controller was designed for (None: open loop).
    """

    record: FlightRecord
    frequency: float
    damping: float
    designed: Optional[float]


def fly_rudder_doublet(vehicle: Vehicle, derivatives: Optional[DerivativeSource],
                       config: Optional[LateralControlConfig] = TARGET) -> Flown:
    """The :data:`RUDDER_DOUBLET`, open loop (``config`` None) or with the lateral controller."""
    if config is None:
        record = simulate(vehicle, RUDDER_DOUBLET)
    else:
        hook = lateral_hook(LateralController(vehicle, config), vehicle, derivatives)
        record = simulate(vehicle, RUDDER_DOUBLET, controller=hook, controller_rate=RATE)
    frequency, damping = dutch_roll_mode(record, *FREE)
    return Flown(record, frequency, damping, None if config is None else config.dutch_roll_damping)


def lateral_proof(vehicle: Vehicle, network: AeroModel, path: Union[str, Path],
                  config: LateralControlConfig = TARGET) -> dict[str, Flown]:
    """Open loop, truth-scheduled and network-scheduled doublets; the figure goes to ``path``."""
    flights = {'open loop': fly_rudder_doublet(vehicle, None, None),
               'truth derivatives': fly_rudder_doublet(vehicle, truth_derivatives(vehicle),
                                                       config),
               'network derivatives': fly_rudder_doublet(
                   vehicle, model_derivatives(network, vehicle), config)}
    plot_rudder_doublet({f'{label} (ζ {f.damping:.3f})': f.record
                         for label, f in flights.items()}, path)
    return flights
