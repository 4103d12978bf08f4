"""``aero-sysid bench`` at tiny sizes: every figure is produced; the pieces behind it are right.

No timing is asserted anywhere. The offline groups run in process on a shared tiny workload;
the DDS groups (trainer, estimator, relay, memory) run in their own test marked ``ros``.
"""

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from aero_sysid.benchmarks import evaluation, scaling, suite
from aero_sysid.benchmarks.latency_driver import latency_summary, OutputMatcher
from aero_sysid.benchmarks.node_latency import max_lossless_rate
from aero_sysid.benchmarks.relay_node import StampCounter
from aero_sysid.benchmarks.results import at_least, at_most, Report
from aero_sysid.identification.forward_mode import DenseLayers, ForwardModeNetwork
from aero_sysid.messages.bagio import open_bag, read_messages
from aero_sysid.messages.records import stamp_ns

OFFLINE = tuple(g for g in suite.GROUPS if g not in suite.DDS_GROUPS)


def _keys(groups):
    return [s.key for s in suite.FIGURES if s.group in groups]


def _value(doc, key):
    for part in key.split('.'):
        doc = doc[part]
    return doc


def _random_layers(seed=3, members=2):
    rng = np.random.default_rng(seed)
    return DenseLayers(
        first_weight=rng.normal(size=(8 * members, 3)), first_bias=rng.normal(size=8 * members),
        hidden_weights=(rng.normal(size=(members, 6, 8)) / 3,),
        hidden_biases=(rng.normal(size=6 * members),),
        output_weight=rng.normal(size=(2, 6 * members)) / members,
        output_bias=rng.normal(size=2), linear=rng.normal(size=(2, 3)), activation='tanh')


@pytest.fixture(scope='module')
def tiny(tmp_path_factory, repo_root, vehicle_file):
    """Options at tiny sizes and the workload (shipped flights, a 20-epoch model) they share."""
    opts = suite.Options(vehicle_file, repo_root / 'bags', tmp_path_factory.mktemp('bench'),
                         suite.TINY, log=lambda text: None)
    return opts, suite.prepare_workload(opts)


def test_offline_groups_give_every_figure_as_a_finite_number(tiny):
    opts, workload = tiny
    report = suite.run(suite.Options(opts.vehicle_file, opts.bags_dir, opts.out_dir, opts.sizes,
                                     OFFLINE, opts.log), workload)
    assert report.errors == {}
    path = opts.out_dir / 'bench.json'
    report.write_json(path)
    doc = json.loads(path.read_text())
    for key in _keys(OFFLINE):
        value = _value(doc, key)
        assert isinstance(value, (int, float)) and math.isfinite(value), key
    for key in _keys(suite.DDS_GROUPS):
        assert _value(doc, key) is None, key                     # not run: null, not missing
    assert (opts.out_dir / 'bench.png').stat().st_size > 0
    table = report.table()
    assert all(spec.label in table for spec in suite.FIGURES)
    # Every method's Jacobian agrees with forward mode; the torch rebuild is the model's function.
    errors = doc['details']['evaluation']['max_relative_jacobian_error']
    assert max(errors[m] for m in ('jacfwd', 'autograd', 'vmap_jacfwd')) < 1e-12
    assert errors['finite_diff'] < 1e-5
    assert errors['forward_mode_float32'] < 1e-5
    assert doc['details']['evaluation']['float32_entry_relative_error'] < 1e-4
    assert doc['details']['evaluation']['torch_rebuild_relative_error'] < 1e-12
    # Replay estimated every sample the estimator's sampler makes of the validation flight.
    assert doc['details']['replay']['samples'] > 0.9 * len(workload.validation)


@pytest.mark.ros
def test_dds_groups_give_every_figure_as_a_finite_number(tiny):
    opts, workload = tiny
    report = suite.run(suite.Options(opts.vehicle_file, opts.bags_dir, opts.out_dir / 'dds',
                                     opts.sizes, suite.DDS_GROUPS, opts.log), workload)
    assert report.errors == {}
    doc = report.to_json()
    for key in _keys(suite.DDS_GROUPS):
        value = _value(doc, key)
        assert isinstance(value, (int, float)) and math.isfinite(value), key
    runs = doc['details']['node_latency']
    for name in ('relay', 'estimator'):
        first = runs[name]['phases'][0]
        assert first['unmatched'] == 0 and first['received'] > 0


def test_bench_command_arguments(tmp_path):
    from aero_sysid.commands import bench

    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args(['--quick', '--json', str(tmp_path / 'b.json'), '--only', 'replay'])
    assert args.quick and args.only == ['replay'] and args.json == tmp_path / 'b.json'
    with pytest.raises(SystemExit):
        parser.parse_args(['--only', 'nonsense'])


def test_finite_differences_and_torch_rebuild_agree_with_forward_mode():
    layers = _random_layers()
    net = ForwardModeNetwork(layers)
    x = np.array([0.3, -0.2, 0.5])
    _, jac = net.evaluate_one(x)
    assert np.allclose(evaluation.finite_difference_jacobian(net, x), jac, atol=1e-7)
    torch = pytest.importorskip('torch')
    f = evaluation.torch_network(layers)
    assert np.allclose(f(torch.from_numpy(x)).numpy(), net.predict(x[None])[0], atol=1e-13)
    assert evaluation.describe(layers) == '3→8→6→2 tanh ×2 members'


def test_scaling_exponent_of_a_power_law():
    sizes = [1e3, 1e4, 1e5]
    assert scaling.exponent(sizes, [2e-3 * n ** 1.5 for n in sizes]) == pytest.approx(1.5)
    assert math.isnan(scaling.exponent([10, 10], [1.0, 2.0]))


def test_loop_bag_continues_the_stamps(tmp_path, repo_root):
    source = repo_root / 'bags' / 'validation_noisy'
    if not (source / 'metadata.yaml').exists():
        pytest.fail('shipped bags missing (aero-sysid make-bags)')
    seconds = scaling.loop_bag(source, tmp_path / 'looped', 1.0)
    with open_bag(source) as reader:
        single = sum(c.msgcount for c in reader.connections if c.topic == 'imu')
        span = (reader.end_time - reader.start_time) * 1e-9
    stamps = [(t, stamp_ns(m.header.stamp)) for _, t, m in
              read_messages(tmp_path / 'looped', topics=['imu'])]
    loops = math.ceil(60.0 / (span + 0.01))
    assert len(stamps) == loops * single
    assert seconds == pytest.approx(loops * (span + 0.01), rel=1e-3)
    assert all(log == header for log, header in stamps)        # header stamps patched too
    assert all(b[0] > a[0] for a, b in zip(stamps, stamps[1:]))


def test_output_matcher_pairs_outputs_with_their_samples_by_value():
    expected = np.arange(40.0).reshape(10, 4) ** 1.5
    matcher = OutputMatcher(expected)
    matcher.published = 10
    order = np.random.default_rng(0).permutation(10)
    for i in order:
        assert matcher.receive(expected[i] * (1 + 1e-13), float(i)) == i
    assert np.array_equal(matcher.received, np.arange(10.0))
    assert matcher.receive(expected[3] + 0.5, 99.0) is None and matcher.unmatched == 1


def test_latency_summary_and_lossless_rate():
    summary = latency_summary(np.arange(1, 101) * 1e-3)        # 1 ... 100 ms
    assert summary['p50'] == pytest.approx(50.5) and summary['max'] == pytest.approx(100.0)
    assert summary['p99'] == pytest.approx(99.01)
    phases = [{'rate_hz': 100.0, 'lost': 0, 'achieved_hz': 100.0},
              {'rate_hz': 1000.0, 'lost': 0, 'achieved_hz': 800.0},   # could not keep pace
              {'rate_hz': 500.0, 'lost': 0, 'achieved_hz': 499.0}]
    assert max_lossless_rate(phases) == 500.0


def test_relay_counts_each_stamp_once_complete():
    counter = StampCounter(kinds=3)
    assert [counter.complete(s) for s in (5, 7, 5, 7, 5, 7, 5)] == [
        False, False, False, False, True, True, False]


def test_report_marks_targets_and_writes_nan_as_null(tmp_path):
    report = Report()
    report.add('a.fast', 'fast', 10.0, 'µs', at_most(15))
    report.add('a.slow', 'slow', 20.0, 'µs', at_most(15))
    report.add('b', 'rate', float('nan'), 'Hz', at_least(500))
    assert [f.status for f in report.figures] == ['PASS', 'MISS', 'n/a']
    report.write_json(tmp_path / 'r.json')
    doc = json.loads((tmp_path / 'r.json').read_text())
    assert doc['a'] == {'fast': 10.0, 'slow': 20.0} and doc['b'] is None
    assert doc['targets']['a.slow']['status'] == 'MISS'
    assert 'MISS' in report.table() and not report.passed_all()


def test_every_required_json_key_is_a_figure():
    keys = {s.key for s in suite.FIGURES}
    required = [f'single_sample_us.{m}' for m in ('forward_mode', 'jacfwd', 'autograd',
                                                  'finite_diff')]
    required += ['batch_samples_per_s.forward_mode', 'batch_samples_per_s.vmap_jacfwd',
                 'replay_samples_per_s', 'replay_realtime_factor', 'max_lossless_rate_hz',
                 'train_seconds_to_target', 'ols_fit_seconds', 'scaling_exponent.replay',
                 'scaling_exponent.train']
    required += [f'node_latency_ms.{k}' for k in ('p50_100hz', 'p99_100hz', 'p50_500hz',
                                                  'p99_500hz', 'relay_p50_100hz')]
    required += [f'peak_rss_mb.{n}' for n in ('sampler', 'trainer', 'estimator')]
    assert set(required) <= keys
    assert Path(suite.__file__).exists()
