"""The paper's lift-curve example: the exact curve, the accuracy reached, the command."""

import json

import numpy as np
import pytest

from aero_sysid import cli
from aero_sysid.commands import lift_curve as command
from aero_sysid.studies.lift_curve import (
    CL_MAX,
    lift_coefficient,
    lift_slope,
    PEAK_SLOPE_PER_RAD,
    run_lift_curve,
    STALL_DEG,
    training_samples,
)


def test_exact_slope_is_the_derivative_of_the_exact_curve():
    alpha = np.linspace(0.0, 20.0, 40001)
    numeric = np.gradient(lift_coefficient(alpha), np.radians(alpha))
    away = np.abs(alpha - STALL_DEG) > 0.01
    np.testing.assert_allclose(lift_slope(alpha)[away], numeric[away], atol=1e-3)
    # Continuous value, slope jumping at the stall (the kink); CL_max at the stall.
    assert lift_coefficient(STALL_DEG) == pytest.approx(CL_MAX)
    assert lift_coefficient(alpha).max() == pytest.approx(CL_MAX)
    assert lift_slope(STALL_DEG - 1e-9) == pytest.approx(0.0, abs=1e-6)
    assert lift_slope(STALL_DEG + 1e-9) == pytest.approx(-0.06 * 180 / np.pi)
    assert PEAK_SLOPE_PER_RAD == pytest.approx(lift_slope(alpha).max())


def test_training_samples_are_fifty_evenly_spaced():
    s = training_samples()
    assert len(s) == 50 and s.input_names == ('alpha',) and s.coefficient_names == ('CL',)
    np.testing.assert_allclose(np.degrees(s.inputs[[0, -1], 0]), [0.0, 20.0])


@pytest.fixture(scope='module')
def result():
    return run_lift_curve(iterations=(0, 100), converged_iterations=1500,
                          polish_iterations=300, grid_points=801)


def test_converged_network_reaches_the_targets(result):
    rows = {r.label: r for r in result.rows}
    conv = rows['converged']
    assert conv.cl_rms < 0.01 * CL_MAX            # target: < 1 % of CL_max (reaches ~0.05 %)
    assert conv.cl_rms < 0.002 * CL_MAX
    assert conv.slope_rms < 0.05 * PEAK_SLOPE_PER_RAD   # target: < 5 % of peak (~1-2 %)
    assert conv.slope_rms < 0.03 * PEAK_SLOPE_PER_RAD
    # Training helps, and the trained network beats both least-squares fits.
    assert conv.slope_rms < rows['100 iterations'].slope_rms < rows['0 iterations'].slope_rms
    for ols in ('OLS linear', 'OLS polynomial (degree 4)'):
        assert conv.cl_rms < 0.2 * rows[ols].cl_rms
        assert conv.slope_rms < 0.2 * rows[ols].slope_rms


def test_untrained_network_is_the_linear_least_squares_fit(result):
    """The linear path starts at OLS and the MLP's output at zero."""
    np.testing.assert_allclose(result.cl['0 iterations'], result.cl['OLS linear'], atol=1e-12)
    np.testing.assert_allclose(result.slope['0 iterations'], result.slope['OLS linear'],
                               atol=1e-10)


def test_command_prints_the_table_and_writes_figures_and_json(tmp_path, monkeypatch, capsys,
                                                              result):
    monkeypatch.setattr(command, 'run_lift_curve',
                        lambda **_: result)
    out = tmp_path / 'lift'
    assert cli.main(['lift-curve', '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'converged' in printed and 'OLS polynomial' in printed
    for name in (command.FIGURE_CL, command.FIGURE_SLOPE):
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    summary = json.loads((out / command.SUMMARY).read_text())
    labels = [r['label'] for r in summary['rows']]
    assert labels[:3] == ['0 iterations', '100 iterations', 'converged']
    assert summary['cl_max'] == pytest.approx(CL_MAX)


def test_command_refuses_a_file_as_output_folder(tmp_path, capsys):
    target = tmp_path / 'file'
    target.write_text('x')
    assert cli.main(['lift-curve', '--out', str(target)]) == 2
    assert 'is not a folder' in capsys.readouterr().err


@pytest.mark.slow
def test_full_paper_settings_reach_the_targets():
    rows = {r.label: r for r in run_lift_curve().rows}
    assert rows['converged'].cl_rms < 0.01 * CL_MAX
    assert rows['converged'].slope_rms < 0.05 * PEAK_SLOPE_PER_RAD
