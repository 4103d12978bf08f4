"""The noise sweep: re-simulated flights, the same comparison, errors growing with the noise.

At 0× the re-simulated flights are the shipped clean ones (same scenario, same seed): the sweep
must give exactly the clean variant's numbers. The command writes its figure and JSON.
"""

import json

import pytest

from aero_sysid import cli
from aero_sysid.errors import ConfigError
from aero_sysid.sampling.vehicle import load_vehicle
from aero_sysid.studies.noise_sweep import run_noise_sweep
from aero_sysid.studies.rpv_study import QUICK, run_variant

FACTORS = ('0', '4')


@pytest.fixture(scope='module')
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp('sweep')
    assert cli.main(['noise-sweep', '--quick', '--factors', *FACTORS, '--out', str(out)]) == 0
    return out, json.loads((out / 'noise_sweep.json').read_text())


def test_command_writes_figure_and_table(sweep):
    out, s = sweep
    assert (out / 'noise_sweep.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert s['factors'] == [0.0, 4.0] and set(s['results']) == {'0x', '4x'}
    assert any(line.startswith('4x') for line in s['table'])


def test_zero_noise_is_the_shipped_clean_variant(sweep, repo_root, vehicle_file):
    if not (repo_root / 'bags' / 'baseline_clean' / 'metadata.yaml').exists():
        pytest.fail('shipped bags missing (aero-sysid make-bags)')
    _, s = sweep
    clean = run_variant(repo_root / 'bags', 'clean', load_vehicle(vehicle_file), QUICK)
    swept = s['results']['0x']['evaluations']['validation_0x']
    for method in ('network', 'ols'):
        shipped = clean.validation.scores[method]
        for c, value in shipped.nrms.items():
            assert swept[method]['nrms'][c] == pytest.approx(value, rel=1e-9), (method, c)


def test_errors_grow_with_noise_and_the_network_never_loses(sweep):
    _, s = sweep
    quiet = s['results']['0x']['evaluations']['validation_0x']
    loud = s['results']['4x']['evaluations']['validation_4x']
    for method in ('network', 'ols'):
        for c in ('CL', 'Cm'):
            assert loud[method]['nrms'][c] > 2 * quiet[method]['nrms'][c], (method, c)
    for e in (quiet, loud):
        for c in ('CL', 'Cm'):
            assert e['network']['nrms'][c] <= e['ols']['nrms'][c] + 1e-12


def test_bad_factor_is_refused(vehicle_file):
    with pytest.raises(ConfigError, match='noise factors must be finite and >= 0'):
        run_noise_sweep(load_vehicle(vehicle_file), QUICK, [1.0, -2.0])
