"""The unmeasured roll gust's bias of the roll slopes, predicted from the measured vertical gust.

A roll mode flown through a Dryden roll gust (first-order, MIL-HDBK-1797's σ_p and break from
σ_w, L_w and b), with the damping acting on the air-relative rate and no label noise: least
squares on the gyro's p̂ comes out low. The noise model, given only the vertical wind's samples,
the flight's exposure factors and its own residual, must predict that bias (on Cl_p̂ and on the
aileron slope that moves with it) as the simulation measures it, stay conservative with noisy
labels, flag the slope when the gust hides most of it, and add nothing in calm air or where
the airframe does not feel the gust. Asked to correct, it must move the slopes to the truth
where the gust dominates Cl's residual, and keep σ over the truth where it does not.
"""

import numpy as np

from aero_sysid.estimation.estimator import derivative_verdicts
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.roll_gust import MAX_ROLL_GUST_SHARE
from aero_sysid.identification.uncertainty import NoiseModel, UncertainModel, with_uncertainty
from aero_sysid.sampling.gusts import ROLL_BREAK, roll_gust_exposure, ROLL_STD
from aero_sysid.sampling.samples import SampleSet
from aero_sysid.sampling.vehicle import Vehicle

from model_factories import linear_model

SPEED, SPAN, ALTITUDE = 50.0, 10.0, 1000.0          # m/s, m, m (L_w = 533 m above 610 m)
SCALE = 1750 * 0.3048
CL_P, CL_DA = -0.5, -0.12                            # the truth's roll damping and control
DT, N = 0.02, 100_000                                # 2000 s at 50 Hz


def _vehicle(damping_gain: float) -> Vehicle:
    """A vehicle whose q̄ S b² / (2 V I'_xx) is ``damping_gain`` (1/s) at SPEED, ρ = 1.2."""
    qbar = 0.5 * 1.2 * SPEED ** 2
    inertia = qbar * 16.0 * SPAN ** 2 / (2 * SPEED * damping_gain)
    return Vehicle(mass=1000.0, ixx=inertia, iyy=2 * inertia, izz=3 * inertia, ixz=0.0,
                   wing_area=16.0, chord=1.6, span=SPAN, air_density=1.2)


def _flight(sigma_w: float, damping_gain: float, seed: int = 0, felt: bool = True,
            label_noise: float = 0.0) -> tuple[SampleSet, Vehicle]:
    """Samples (p_hat, aileron) → Cl of a roll mode in a roll gust of vertical σ ``sigma_w``.

    ``felt=False``: an airframe whose damping ignores the roll gust (JSBSim's pa28 tables);
    ``label_noise``: the standard deviation of white noise on Cl.
    """
    rng = np.random.default_rng(seed)
    vehicle = _vehicle(damping_gain)
    sigma_p = ROLL_STD * sigma_w / np.sqrt(SCALE * SPAN)            # rad/s
    brk = ROLL_BREAK * SPEED / np.sqrt(SCALE * SPAN)                # 1/s
    a = abs(CL_P) * damping_gain                                    # roll mode, 1/s
    lp = a * 2 * SPEED / SPAN / abs(CL_P)                           # L per unit Cl, 1/s² / p̂
    decay = np.exp(-brk * DT)
    gust = np.empty(N)
    gust[0] = sigma_p * rng.normal()
    shocks = sigma_p * np.sqrt(1 - decay ** 2) * rng.normal(size=N)
    for i in range(1, N):                          # exact discretisation of the first order
        gust[i] = decay * gust[i - 1] + shocks[i]
    gust *= felt
    t = np.arange(N) * DT
    aileron = 0.03 * np.sin(0.9 * t) + 0.02 * np.sin(2.3 * t + 1.0) + 0.01 * np.sin(5.1 * t)
    p = np.zeros(N)
    hat = SPAN / (2 * SPEED)
    for i in range(1, N):                          # ṗ = L (Cl_p p̂_air + Cl_δa δa), RK2
        def p_dot(rate: float, j: int) -> float:
            return lp * (CL_P * (rate - gust[j]) * hat + CL_DA * aileron[j])
        mid = p[i - 1] + 0.5 * DT * p_dot(p[i - 1], i - 1)
        p[i] = p[i - 1] + DT * p_dot(mid, i - 1)
    cl = CL_P * (p - gust) * hat + CL_DA * aileron + label_noise * rng.normal(size=N)
    wind = sigma_w * rng.normal(size=N)            # only its variance is used
    exposure = roll_gust_exposure(wind, np.full(N, SPEED), np.full(N, 0.5 * 1.2 * SPEED ** 2),
                                  np.full(N, ALTITUDE), vehicle)
    return SampleSet(t, np.column_stack([p * hat, aileron]), cl[:, None],
                     ('p_hat', 'aileron'), ('Cl',), roll_gust=exposure), vehicle


def _noise(flight: SampleSet) -> tuple[NoiseModel, OlsModel]:
    ols = OlsModel.fit(flight)
    model = linear_model(ols.theta[:, 1:], ols.theta[:, 0], flight.inputs,
                          (flight.input_names, flight.coefficient_names))
    noise = NoiseModel.from_model(with_uncertainty(model, flight))
    assert noise is not None
    return noise, ols


def test_the_predicted_roll_gust_bias_is_the_one_least_squares_shows():
    # A moderate gust on a well damped airframe: the attenuation f and the bias of both slopes.
    flight, _ = _flight(sigma_w=1.0, damping_gain=6.0)
    noise, ols = _noise(flight)
    error = ols.theta[0, 1:] - np.array([CL_P, CL_DA])
    assert error[0] > 0.2 * abs(CL_P)              # the gust's attenuation is real here
    # Finite flight: 2000 s hold about 3500 independent stretches of the gust (break 1.8 rad/s),
    # a few per cent of standard error on each (co)variance; RK2 at 50 Hz on a 3 rad/s mode is
    # exact to 1e-3. 12 % covers both; leaving out the 1 / (1 − f) would be 37 % low.
    np.testing.assert_allclose(noise.roll_gust[0], np.abs(error), rtol=0.12)
    assert abs(noise.vertical_gust_std - 1.0) < 0.01   # 1e5 white samples: 0.2 % standard error


def test_the_residual_tells_the_true_attenuation_where_the_estimate_allows_two():
    # A strong gust (predicted var(p̂_g) > var(p̂⊥)): a weakly damped airframe barely moved
    # (f 0.46) and the true, well damped one (f 0.82) explain the same estimate. Cl's residual
    # is the gust's moment the regressors cannot take up (no label noise here), which rules out
    # anything above the truth, and the largest f it allows is the truth. The same sampling
    # error as above bounds f: 0.05 (at f = 0.8, 12 % of 1 − f); the smaller root is 0.36 off.
    for sigma_w, gain in ((3.0, 6.0), (3.0, 1.0)):
        flight, _ = _flight(sigma_w=sigma_w, damping_gain=gain)
        noise, ols = _noise(flight)
        truth = (ols.theta[0, 1] - CL_P) / -CL_P              # β̂_p = (1 − f) β_p
        assert truth > 0.6
        assert abs(noise.roll_gust_share - truth) < 0.05, (sigma_w, gain)


def _corrected(flight: SampleSet) -> tuple[NoiseModel, np.ndarray, np.ndarray, np.ndarray]:
    """The corrected OLS model's noise model, slopes, σ of the slopes and the model itself."""
    ols = OlsModel.fit(flight)
    model = linear_model(ols.theta[:, 1:], ols.theta[:, 0], flight.inputs,
                          (flight.input_names, flight.coefficient_names))
    corrected = with_uncertainty(model, flight, correct_roll_gust=True)
    noise = NoiseModel.from_model(corrected)
    assert noise is not None
    _, jac, _, std = UncertainModel(corrected).evaluate(flight.inputs[:1])
    centre = flight.inputs.mean(axis=0, keepdims=True)
    np.testing.assert_allclose(corrected.predict(centre), model.predict(centre), rtol=1e-12)
    return noise, jac[0, 0], std[0, 0], ols.theta[0, 1:]


def test_the_correction_recovers_the_slopes_where_the_gust_fills_the_residual():
    # Exact labels: the residual is the gust's moment, the largest attenuation it allows is the
    # truth (above: within 0.05), and the slopes moved by the Sherman-Morrison shift come back
    # to the truth: measured within 1.8 % (Cl_p̂) and 3.8 % (Cl_δa) on the three flights, from
    # OLS's 37-82 % low. 6 % allows f's own sampling error (0.02 in f is 6 % of 1/(1 - f) at
    # f 0.68); without the 1/(1 - f) the moderate flight's Cl_p̂ would be 23 % low.
    truth = np.array([CL_P, CL_DA])
    for sigma_w, gain in ((1.0, 6.0), (3.0, 6.0), (3.0, 1.0)):
        flight, _ = _flight(sigma_w=sigma_w, damping_gain=gain)
        noise, slopes, _, ols = _corrected(flight)
        assert noise.roll_gust_corrected
        assert ols[0] - CL_P > 0.3 * abs(CL_P)           # OLS's Cl_p̂ far off
        np.testing.assert_allclose(slopes, truth, rtol=0.06)


def test_with_noisy_labels_the_correction_overshoots_inside_its_sigma():
    # Label noise as large as the gust's moment: the residual no longer bounds f, the largest
    # f overshoots (measured: Cl_p̂ 35 % and 65 % too steep), and the σ of the correction, half
    # the range of slopes the flight allows, still holds the truth at the 90 % interval
    # (1.645σ 0.25 and 0.53 against errors 0.17 and 0.33).
    truth = np.array([CL_P, CL_DA])
    for sigma_w, gain in ((1.0, 6.0), (3.0, 1.0)):
        clean, _ = _flight(sigma_w=sigma_w, damping_gain=gain)
        gust_part = float(OlsModel.fit(clean).residual_std[0])
        noisy, _ = _flight(sigma_w=sigma_w, damping_gain=gain, label_noise=gust_part)
        noise, slopes, std, _ = _corrected(noisy)
        assert noise.roll_gust_corrected
        assert np.all(np.abs(slopes - truth) <= 1.645 * std), (slopes, std)


def test_label_noise_leaves_the_attenuation_conservative():
    # White label noise as large as the gust's own moment in the residual: the residual no
    # longer bounds f at the truth, and the largest f it allows is above it (so the σ still
    # holds the error), but no more than the prediction's scale allows (λ ≤ 2).
    clean, _ = _flight(sigma_w=1.0, damping_gain=6.0)
    noise, ols = _noise(clean)
    gust_part = float(ols.residual_std[0])                # the exact labels' residual
    noisy, _ = _flight(sigma_w=1.0, damping_gain=6.0, label_noise=gust_part)
    noise, ols = _noise(noisy)
    truth = (ols.theta[0, 1] - CL_P) / -CL_P
    assert truth - 0.05 < noise.roll_gust_share < MAX_ROLL_GUST_SHARE, (noise.roll_gust_share,
                                                                      truth)
    assert noise.roll_gust[0, 0] > 0.9 * abs(ols.theta[0, 1] - CL_P)


def test_a_gust_that_hides_the_damping_flags_it_and_calm_air_adds_nothing():
    # f 0.96 in truth: above the cap, so σ = 9 |β̂| on Cl_p̂, which the estimator flags.
    strong, _ = _flight(sigma_w=12.0, damping_gain=1.0, seed=1)
    noise, ols = _noise(strong)
    assert noise.roll_gust_share == MAX_ROLL_GUST_SHARE
    capped, slopes, _, least = _corrected(strong)    # beyond the cap: not corrected
    assert not capped.roll_gust_corrected
    np.testing.assert_allclose(slopes, least, rtol=1e-12)
    model = linear_model(ols.theta[:, 1:], ols.theta[:, 0], strong.inputs,
                          (strong.input_names, strong.coefficient_names))
    lines = derivative_verdicts(with_uncertainty(model, strong), strong.inputs)
    assert [line for line in lines if line.startswith('Cl/p_hat')][0].endswith('not identifiable')
    # Calm air: the vertical wind is constant, so no roll gust is predicted.
    calm = SampleSet(strong.stamps, strong.inputs, strong.coefficients, strong.input_names,
                     strong.coefficient_names,
                     roll_gust=strong.roll_gust * np.array([0.0, 1.0, 1.0, 1.0]) + [2.0, 0, 0, 0])
    still, _ = _noise(calm)
    assert still.roll_gust_share == 0.0 and np.all(still.roll_gust == 0.0)
    unmoved, slopes, _, least = _corrected(calm)
    assert not unmoved.roll_gust_corrected
    np.testing.assert_allclose(slopes, least, rtol=1e-12)


def test_a_flight_whose_roll_rate_ignores_the_predicted_gust_drops_the_term():
    # The vertical gust is measured, but the airframe does not roll with a roll gust: the p̂
    # it would add (k var(p̂_g), even at the estimate's damping) is several times all of the
    # p̂ the controls do not explain, and the exact labels leave no residual for its moment.
    flight, _ = _flight(sigma_w=3.0, damping_gain=6.0, felt=False)
    noise, ols = _noise(flight)
    np.testing.assert_allclose(ols.theta[0, 1:], [CL_P, CL_DA], rtol=1e-6)   # no gust: exact
    assert noise.roll_gust_share == 0.0 and np.all(noise.roll_gust == 0.0)
    assert abs(noise.vertical_gust_std - 3.0) < 0.03
