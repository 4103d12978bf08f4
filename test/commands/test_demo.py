"""``aero-sysid demo --quick`` end to end: every stage runs, the summary holds the numbers.

The numbers are checked against what the stages themselves must give: the replayed estimates
are the network's on the same bag (so they sit close to the offline estimate, and the truth is
as far as the sensor noise puts it), the closed loop is near its target short period, and every
file listed exists.
"""

import json
import subprocess
import sys

import pytest

from aero_sysid.studies.truth import read_truth

PNG = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def demo(tmp_path_factory, repo_root):
    if not (repo_root / 'bags' / 'baseline_clean' / 'metadata.yaml').exists():
        pytest.fail('shipped bags missing (aero-sysid make-bags)')
    out = tmp_path_factory.mktemp('demo') / 'out'
    run = subprocess.run([sys.executable, '-m', 'aero_sysid.cli', 'demo', '--quick', '--out',
                          str(out)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return out, json.loads((out / 'summary.json').read_text()), run.stdout


def test_demo_prints_progress_and_where_the_outputs_went(demo):
    out, _, stdout = demo
    lines = stdout.splitlines()
    stages = ('lift curve', 'RPV study', 'replay', 'closed loop', 'lateral study',
              'lateral closed loop')
    for i, stage in enumerate(stages):
        assert f'demo [{i + 1}/{len(stages)}] {stage} ...' in lines
    assert any(line.startswith('rpv-study: stall: simulating stall_check') for line in lines)
    assert lines[-1].startswith('demo: done in ') and str(out.resolve()) in lines[-1]
    summary = (out / 'summary.md').read_text()
    for heading in ('## Lift curve', '## RPV study', '## Replay', '## Closed-loop doublet',
                    '## Lateral-directional study (6-DOF)', '## Lateral closed loop', '## Files'):
        assert heading in summary


def test_summary_has_every_stage_and_number(demo):
    out, s, _ = demo
    assert s['quick'] is True
    assert set(s['stage_times_s']) == {'lift curve', 'RPV study', 'replay', 'closed loop',
                                       'lateral study', 'lateral closed loop'}
    # The Dutch-roll damping designed is the one flown: within 5 % on the network's derivatives
    # (their error on the noisy flight; test_lateral_control.py holds the tighter truth case).
    loop = s['lateral_closed_loop']['network derivatives']
    assert loop['damping'] == pytest.approx(loop['designed_damping'], rel=0.05)
    assert loop['damping'] > s['lateral_closed_loop']['open loop']['damping'] + 0.15
    # The lateral study's own targets (never worse than OLS beyond its standard error; Cl_p,
    # Cn_r, Cl_beta, Cn_beta within 10 % clean, 25 % noisy or turbulent), checked by the study.
    assert s['lateral_study']['targets_missed'] == {
        'lateral_clean': [], 'lateral_noisy': [], 'lateral_turbulent': []}
    rows = {r['label']: r for r in s['lift_curve']['rows']}
    assert rows['converged']['slope_rms_percent_of_peak'] < 5.0
    assert set(s['rpv_study']) == {'clean', 'noisy', 'turbulent', 'stall'}
    for name, result in s['rpv_study'].items():
        for flight, methods in result['evaluations'].items():
            net, ols = methods['network'], methods['ols']
            for c in ('CL', 'Cm'):
                # Never loses to OLS beyond 1 %: where the guard kept OLS the two differ by
                # rounding (~1e-12 relative); where it did not, the figure's standard error on
                # these flights is >= 5 % of it (docs/results.md, seed spread), and seeds or CPU
                # kernels may move the network by that much, so 1 % is well inside it.
                assert net['nrms'][c] <= 1.01 * ols['nrms'][c], (name, flight, c)
            assert set(net['linear_median_relative_error']) == {
                'CL_alpha', 'Cm_alpha', 'Cm_q_hat', 'Cm_elevator'}
    assert s['rpv_study']['clean']['evaluations']['validation_clean']['network']['nrms']['Cm'] \
        < 0.03
    assert s['stall_ratios_ols_over_network']['stall_check']['CL_alpha'] >= 3.0


def test_every_listed_file_exists_and_figures_are_png(demo):
    out, s, _ = demo
    assert 'summary.json' in s['files'] and 'summary.md' in s['files']
    pngs = [f for f in s['files'] if f.endswith('.png')]
    assert len(pngs) >= 20
    for f in s['files']:
        assert (out / f).exists(), f
    for f in pngs:
        assert (out / f).read_bytes()[:8] == PNG, f
    for name in ('rpv_study/rpv_noisy_CL.png', 'rpv_study/rpv_noisy_Cm.png',
                 'rpv_study/rpv_noisy_derivatives.png', 'rpv_study/rpv_noisy_training.png',
                 'rpv_study/rpv_stall_lift_curve.png', 'pitch_doublet.png'):
        assert name in s['files'], name


def test_replay_bag_holds_the_estimator_output(demo):
    out, s, _ = demo
    replay = s['replay']
    estimates = read_truth(out / 'replay_validation_noisy',
                           topics=('coefficients', 'derivatives'))
    assert len(estimates['coefficients'].stamps) == replay['estimates'] > 2000
    assert estimates['derivatives'].cols == ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')
    assert replay['matched_to_samples'] > 0.95 * replay['estimates']
    # Same network, same inputs up to the interpolation of odometry (linear live, cubic offline).
    assert max(replay['max_difference_from_offline_estimate'].values()) < 0.02
    # At the measured inputs the sensor noise sets the error: far above the model's 0.05.
    assert 0.05 < replay['nrms_vs_truth']['Cm'] < 0.3


def test_closed_loop_reaches_the_target_short_period(demo):
    _, s, _ = demo
    loop = s['closed_loop']
    target = loop['target']
    for label in ('network derivatives', 'exact derivatives'):
        mode = loop['short_period'][label]
        assert mode['frequency_rad_s'] == pytest.approx(target['frequency_rad_s'], rel=0.1)
        assert mode['damping'] == pytest.approx(target['damping'], rel=0.1)
    assert loop['short_period']['open loop']['damping'] < 0.75
