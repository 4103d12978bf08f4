"""The pitch controller flown in the simulator: derivative sources, loop, modal fit, figure.

:func:`pitch_hook` closes :class:`~aero_sysid.control.pitch_control.PitchController` around
:func:`~aero_sysid.sim.flight.simulate` through its ``controller`` hook. The derivatives come from
a :data:`DerivativeSource`: :func:`truth_derivatives` (the simulator's exact Jacobian) or
:func:`model_derivatives` (a trained network, evaluated by
:class:`~aero_sysid.estimation.estimator.Estimator` exactly as the estimator node evaluates it).
:func:`short_period_mode` measures the short period of a flight from its free response and
:func:`plot_doublet` draws doublet responses side by side.
"""

import io
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence, Union

from matplotlib.figure import Figure
import numpy as np

from aero_sysid.atomic_file import atomic_write_bytes
from aero_sysid.control.pitch_control import Actuator, PitchController
from aero_sysid.errors import ConfigError
from aero_sysid.estimation.estimator import Estimator
from aero_sysid.identification.model import AeroModel
from aero_sysid.messages import frames
from aero_sysid.messages.arrays import LabelledArray
from aero_sysid.sampling import kinematics
from aero_sysid.sampling.samples import GUST_INPUTS, Sample
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim.actuators import CONTROL_NAMES, SURFACE_SERVO
from aero_sysid.sim.aerodynamics import ALPHA, COEFFICIENT_NAMES, INPUT_NAMES, RpvAerodynamics
from aero_sysid.sim.aircraft import ANGULAR_VELOCITY, CONTROL_POSITION, CONTROL_RATE, QUATERNION
from aero_sysid.sim.flight import Controller, FlightRecord, MeasuredState, STEP

# At one tick: (derivatives or None if unreadable, valid, reason), or None when no estimate
# arrives at this tick.
TickEstimate = tuple[Optional[LabelledArray], bool, str]
DerivativeSource = Callable[[float, MeasuredState], Optional[TickEstimate]]


def simulator_actuator(controller_rate: float) -> Actuator:
    """The simulator's elevator servo and loop delay, as the design models them.

    The delay is one integration step (the hook's computation delay) plus half the command
    period (the sample-and-hold), for a controller called at ``controller_rate`` Hz.
    """
    return Actuator(SURFACE_SERVO.natural_frequency, SURFACE_SERVO.damping,
                    STEP + 0.5 / controller_rate)


def _inputs(names: Sequence[str], vehicle: Vehicle, m: MeasuredState) -> np.ndarray:
    """Model inputs (len(names),) from a measured state; α̇ is not measured (taken as 0)."""
    return kinematics.model_inputs(
        names, vehicle, airspeed=np.array([m.airspeed]), alpha=np.array([m.alpha]),
        beta=np.array([m.beta]), rates=np.asarray(m.angular_velocity)[None],
        alpha_dot=np.zeros(1),
        controls={n: m.controls[i:i + 1] for i, n in enumerate(CONTROL_NAMES)})[0]


def truth_derivatives(vehicle: Vehicle, aero: RpvAerodynamics = RpvAerodynamics()
                      ) -> DerivativeSource:
    """The exact Jacobian (all six coefficients, all eleven inputs) at the measured state.

    No entry of the Jacobian depends on α̇, so leaving it out of the state costs nothing.
    """
    def source(t: float, m: MeasuredState) -> Optional[TickEstimate]:
        jacobian = aero.jacobian(_inputs(INPUT_NAMES, vehicle, m))
        return LabelledArray(jacobian, COEFFICIENT_NAMES, INPUT_NAMES), True, ''
    return source


def model_derivatives(model: AeroModel, vehicle: Vehicle) -> DerivativeSource:
    """A network's derivatives at the measured state, through :meth:`Estimator.estimate`.

    Raises:
        ConfigError: the model takes 'alpha_dot_hat' or a rotational-gust input, which the
            measured state lacks.
    """
    missing = [n for n in model.input_names if n == 'alpha_dot_hat' or n in GUST_INPUTS]
    if missing:
        raise ConfigError(f'model_derivatives: the simulator hook measures no '
                          f'{", ".join(missing)}')
    estimator = Estimator(model)

    def source(t: float, m: MeasuredState) -> Optional[TickEstimate]:
        estimate = estimator.estimate(Sample(t, _inputs(model.input_names, vehicle, m), None))
        return estimate.derivative_array(), estimate.valid, estimate.reason
    return source


def pitch_hook(controller: PitchController, vehicle: Vehicle,
               derivatives: Optional[DerivativeSource]) -> Controller:
    """A :func:`~aero_sysid.sim.flight.simulate` controller: derivatives in, elevator out.

    At every tick the source's estimate, if any, goes to
    :meth:`PitchController.update_derivatives` stamped with the tick time; then the command uses
    the measured α, gyro q, airspeed and the density at the measured altitude. ``derivatives``
    None: none ever arrive (the controller stays on its fallback gains).
    """
    def hook(t: float, m: MeasuredState) -> dict[str, float]:
        estimate = None if derivatives is None else derivatives(t, m)
        if estimate is not None:
            controller.update_derivatives(estimate[0], t, estimate[1], estimate[2])
        return {'elevator': controller.command(t, m.alpha, float(m.angular_velocity[1]),
                                               m.airspeed, float(vehicle.density(m.altitude)))}
    return hook


def short_period_mode(record: FlightRecord, start: float, duration: float, *,
                      period: float = 0.02,
                      band: tuple[float, float] = (2.0, 20.0)) -> tuple[float, float]:
    """Natural frequency (rad/s) and damping ratio of the short period, from the free response.

    A linear map ``x[k+1] = Φ x[k]`` is fitted by least squares to the true longitudinal state
    (u, w, q, θ, altitude, elevator position and rate, elevator command; deviations from trim)
    sampled every ``period`` s (the controller period, so a held command is a state too) over
    ``[start, start + duration]`` s; the modes are λ = ln(eig Φ)/period and the short period is
    the oscillatory mode of highest frequency within ``band`` (rad/s).

    Raises:
        ValueError: no oscillatory mode in ``band`` (e.g. the window holds no free response).
    """
    _, theta, _ = frames.euler_from_attitude(
        frames.quaternion_to_matrix(record.states[:, QUATERNION]))
    trim = record.trim
    x = np.column_stack([
        record.states[:, 3] - trim.state[3], record.states[:, 5] - trim.state[5],
        record.states[:, ANGULAR_VELOCITY][:, 1], theta - trim.theta,
        record.states[:, 2] - trim.state[2],
        record.states[:, CONTROL_POSITION][:, 0] - trim.controls[0],
        record.states[:, CONTROL_RATE][:, 0], record.commands[:, 0] - trim.controls[0]])
    stride = int(round(period / STEP))
    window = x[int(round(start / STEP)):int(round((start + duration) / STEP)) + 1:stride]
    phi = np.linalg.lstsq(window[:-1], window[1:], rcond=None)[0].T
    with np.errstate(divide='ignore', invalid='ignore'):   # a zero eigenvalue: no mode
        modes = np.log(np.linalg.eigvals(phi).astype(complex)) / (stride * STEP)
    pairs = [m for m in modes
             if np.isfinite(m) and m.imag > 1e-6 and band[0] <= abs(m) <= band[1]]
    if not pairs:
        raise ValueError(f'no oscillatory mode between {band[0]:g} and {band[1]:g} rad/s in '
                         f'[{start:g}, {start + duration:g}] s')
    mode = max(pairs, key=abs)
    return float(abs(mode)), float(-mode.real / abs(mode))


def plot_doublet(records: Mapping[str, FlightRecord], path: Union[str, Path], *,
                 title: str = 'Elevator doublet: pitch rate, angle of attack, elevator') -> None:
    """Write a PNG of q (deg/s), α (deg) and elevator (deg) against time, one line per record.

    ``records`` maps a legend label (e.g. 'open loop', 'network derivatives') to a flight.

    Raises:
        OSError: ``path`` cannot be written.
    """
    fig = Figure(figsize=(8.0, 7.0), dpi=110)
    axes = fig.subplots(3, 1, sharex=True)
    for label, record in records.items():
        trim = record.trim
        axes[0].plot(record.time, np.degrees(record.states[:, ANGULAR_VELOCITY][:, 1]),
                     lw=1.2, label=label)
        axes[1].plot(record.time, np.degrees(record.inputs[:, ALPHA] - trim.alpha), lw=1.2,
                     label=label)
        axes[2].plot(record.time, np.degrees(record.states[:, CONTROL_POSITION][:, 0]
                                             - trim.controls[0]), lw=1.2, label=label)
    for ax, ylabel in zip(axes, ('q (deg/s)', 'α - α_trim (deg)', 'δe - δe_trim (deg)')):
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=10)
    axes[0].legend(fontsize=8)
    axes[2].set_xlabel('time (s)')
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png')
    atomic_write_bytes(path, buf.getvalue())

