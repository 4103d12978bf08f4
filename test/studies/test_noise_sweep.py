"""The noise sweep: re-simulated flights, the same comparison, errors growing with the noise.

At 0× the re-simulated flights are the shipped clean ones (same scenario, same seed): the same
decoded bags within the float error of the simulation, hence the same OLS numbers within that
error. The network's numbers are not compared bit for bit: training amplifies last-bit input
differences (math-library kernels differ per CPU), so the network is held to a property
instead, never losing to OLS by more than the figure's standard error. The command writes its
figure and JSON.
"""

from dataclasses import replace
import json

import pytest

from aero_sysid import cli
from aero_sysid.commands.make_bags import bag_differences
from aero_sysid.errors import ConfigError
from aero_sysid.parameters import load_vehicle
from aero_sysid.studies.noise_sweep import run_noise_sweep, write_flights
from aero_sysid.studies.rpv_study import QUICK, run_stall, run_variant, VARIANTS
from aero_sysid.studies.seed_spread import margins, SAME_MODEL

FACTORS = ('0', '4')


@pytest.fixture(scope='module')
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp('sweep')
    assert cli.main(['noise-sweep', '--quick', '--factors', *FACTORS, '--out', str(out)]) == 0
    return out, json.loads((out / 'noise_sweep.json').read_text())


@pytest.fixture(scope='module')
def clean(repo_root, vehicle_file):
    if not (repo_root / 'bags' / 'baseline_clean' / 'metadata.yaml').exists():
        pytest.fail('shipped bags missing (aero-sysid make-bags)')
    return run_variant(repo_root / 'bags', 'clean', load_vehicle(vehicle_file), QUICK)


def test_command_writes_figure_and_table(sweep):
    out, s = sweep
    assert (out / 'noise_sweep.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert s['factors'] == [0.0, 4.0] and set(s['results']) == {'0x', '4x'}
    assert any(line.startswith('4x') for line in s['table'])


def test_zero_noise_is_the_shipped_clean_variant(sweep, clean, repo_root, vehicle_file,
                                                 tmp_path):
    for flight, path in write_flights(load_vehicle(vehicle_file), 0.0, tmp_path).items():
        assert bag_differences(path, repo_root / 'bags' / f'{flight}_clean') == [], flight
    _, s = sweep
    swept = s['results']['0x']['evaluations']['validation_0x']
    for c, value in clean.validation.scores['ols'].nrms.items():
        # OLS is a least-squares solve on bag values equal to <= 1e-14 relative (measured
        # under the three kernel settings): its NRMS moves by at most ~cond(regressors) x that,
        # cond 5e4 here, so ~5e-10 (measured 2e-11 natively); 1e-6 keeps margin and is far
        # below what another flight or sampler setting changes (> 1e-3).
        assert swept['ols']['nrms'][c] == pytest.approx(value, rel=1e-6), c


def _never_loses(comparison, evaluation, seed):
    """No CL/Cm NRMS worse than OLS's by more than one standard error of the difference.

    Linear-region derivatives are not asserted: the network loses to OLS beyond it on Cm_alpha
    on the clean flight for every seed, on CL_alpha there and Cm_alpha in turbulence for 3 of
    5 seeds (docs/results.md, seed spread).

    The standard error is the figure's network − OLS difference's on this flight (autocorrelated
    samples; seed_spread): a network within it is not told apart from OLS by another flight of
    the same kind, and seeds and CPU kernels move the network's figures by about that much.
    """
    lost = [m for m in margins(comparison, evaluation, seed) if m.is_coefficient and m.loses]
    assert lost == [], lost


def test_errors_grow_with_noise_and_the_network_never_loses(sweep):
    _, s = sweep
    quiet = s['results']['0x']['evaluations']['validation_0x']
    loud = s['results']['4x']['evaluations']['validation_4x']
    for method in ('network', 'ols'):
        for c in ('CL', 'Cm'):
            # 4x the noise: the NRMS at least doubles (measured 5-40x), far outside seed spread.
            assert loud[method]['nrms'][c] > 2 * quiet[method]['nrms'][c], (method, c)
    for factor in ('0x', '4x'):
        e = s['results'][factor]['evaluations'][f'validation_{factor}']
        se = s['results'][factor]['nrms_difference_standard_error']
        for c in ('CL', 'Cm'):
            # One standard error of the difference, plus rounding where the guard kept OLS
            # (the same model in torch and numpy: SAME_MODEL): see _never_loses.
            margin = se[c] + SAME_MODEL * e['ols']['nrms'][c]
            assert e['network']['nrms'][c] <= e['ols']['nrms'][c] + margin, (factor, c)


def test_network_never_loses_to_ols_on_the_clean_flight(clean):
    _never_loses('clean', clean.validation, 0)


@pytest.mark.slow
@pytest.mark.parametrize('variant', VARIANTS + ('stall',))
@pytest.mark.parametrize('seed', range(5))
def test_network_never_loses_to_ols_over_seeds(repo_root, vehicle_file, variant, seed):
    """The seed sweep: every shipped comparison, five training seeds (docs/results.md)."""
    config = replace(QUICK, training=replace(QUICK.training, seed=seed))
    vehicle = load_vehicle(vehicle_file)
    result = (run_stall(repo_root / 'bags', vehicle, config) if variant == 'stall'
              else run_variant(repo_root / 'bags', variant, vehicle, config))
    for evaluation in result.evaluations.values():
        _never_loses(variant, evaluation, seed)


def test_bad_factor_is_refused(vehicle_file):
    with pytest.raises(ConfigError, match='noise factors must be finite and >= 0'):
        run_noise_sweep(load_vehicle(vehicle_file), QUICK, [1.0, -2.0])
