"""The lateral-directional (6-DOF) study: reference, targets, "never lose to OLS", the command.

- The reference of every lateral derivative is the recorded truth column (no α̇ term), and on
  the noise-free flight it is the simulator's constant, which OLS recovers.
- With the QUICK settings (seconds per fit) on the clean and noisy flights, and with the full
  settings on all three variants (slow), every target of :mod:`aero_sysid.studies.lateral_study`
  is met: no figure worse than OLS by more than its standard error, Cl_p, Cn_r, Cl_β, Cn_β within
  10 % (clean) and 25 % (noise, turbulence).
"""

import json

import numpy as np
import pytest

from aero_sysid import cli
from aero_sysid.errors import ConfigError
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.sim.aerodynamics import RpvAerodynamics
from aero_sysid.studies.lateral_study import (
    ASSESSED,
    COEFFICIENTS,
    LATERAL_DEFAULT,
    LATERAL_QUICK,
    margins,
    run_lateral,
    target_misses,
    TARGETED,
)
from aero_sysid.studies.rpv_study import key, load_flight, QUICK, VARIANTS


def test_the_reference_is_the_model_constant_and_ols_recovers_it_on_clean_data(bags, vehicle):
    flight = load_flight(bags / 'lateral_clean', vehicle, LATERAL_QUICK.sampler, pairs=ASSESSED)
    aero = RpvAerodynamics()
    constants = {'Cl_p_hat': aero.cl_p, 'Cn_r_hat': aero.cn_r, 'Cl_beta': aero.cl_beta,
                 'Cn_beta': aero.cn_beta, 'Cl_aileron': aero.cl_aileron,
                 'Cn_rudder': aero.cn_rudder}
    for name, value in constants.items():
        assert np.array_equal(flight.reference[name], flight.recorded[name])   # no α̇ term
        np.testing.assert_allclose(flight.reference[name], value, rtol=1e-12)  # float64 only
    ols = OlsModel.fit(flight.samples)
    jac = ols.jacobian(flight.true_inputs[:1])[0]
    s = flight.samples
    for c, n in ASSESSED:
        found = jac[s.coefficient_names.index(c), s.input_names.index(n)]
        # Noise-free labels carry the differentiator's error (Cl labels 0.5 % NRMS from the
        # truth, measured); OLS on them was measured within 0.12 % of each constant: 1 %.
        assert found == pytest.approx(constants[key(c, n)], rel=0.01), key(c, n)


def test_the_quick_study_meets_every_target_on_the_clean_and_noisy_flights(bags, vehicle,
                                                                         tmp_path, capsys):
    out = tmp_path / 'study'
    assert cli.main(['lateral-study', '--quick', '--variant', 'clean', '--bags', str(bags),
                     '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'lateral-study: lateral_clean: every target met' in printed
    summary = json.loads((out / 'lateral_study.json').read_text())
    assert summary['targets_missed'] == {'lateral_clean': []}
    evaluation = summary['results']['lateral_clean']['evaluations']['lateral_validation_clean']
    for k in TARGETED:
        # Measured <= 0.01 % (network, quick settings); 10 % is the study's target.
        assert evaluation['network']['linear_median_relative_error'][k] <= 0.10
    for name in [f'rpv_lateral_clean_{c}.png' for c in COEFFICIENTS] + [
            'rpv_lateral_clean_derivatives.png', 'lateral_study.md']:
        assert (out / name).stat().st_size > 0, name
    assert (out / 'rpv_lateral_clean_Cl.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    noisy = run_lateral(bags, 'noisy', vehicle, LATERAL_QUICK)
    # Targets: no figure worse than OLS beyond its SE, Cl_p, Cn_r, Cl_β, Cn_β within 25 %
    # (measured 2.7-15.0 %: p̂ follows δa within the 0.03 s roll mode, so the control noise biases
    # both Cl_p and Cl_δa, by the same amount in both methods).
    assert target_misses(noisy, 'noisy') == []
    assert {m.figure for m in margins(noisy)} == (
        {f'nrms_{c}' for c in COEFFICIENTS} | {key(c, n) for c, n in ASSESSED})


def test_bad_variants_and_samplers_are_refused(bags, vehicle):
    with pytest.raises(ConfigError, match="variant 'windy' unknown"):
        run_lateral(bags, 'windy', vehicle, LATERAL_QUICK)
    with pytest.raises(ConfigError, match='sampler must map the lateral axis set'):
        run_lateral(bags, 'clean', vehicle, QUICK)


@pytest.mark.slow
@pytest.mark.parametrize('variant', VARIANTS)
def test_the_full_study_meets_every_target(bags, vehicle, variant):
    result = run_lateral(bags, variant, vehicle, LATERAL_DEFAULT)
    assert target_misses(result, variant) == []
