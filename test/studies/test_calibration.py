"""Uncertainty calibration on the shipped simulator flights (train baseline, score validation).

The derivative errors on these flights are mostly a steady errors-in-variables bias, the same on
every sample, so a calibrated interval either holds it on (nearly) every sample or on none: the
coverage saturates at 1 once the interval is wider than the bias. What is asserted is therefore
the lower bound (at least 80 % of the samples inside ±1.645σ) together with sharpness (median
half-width at most 4 median absolute errors), which is what keeps a saturated coverage from being
bought with a uselessly wide interval. The measured table is in docs/results.md.
"""

import pytest

from aero_sysid.parameters import load_vehicle
from aero_sysid.studies.calibration import format_table, run_variant


def test_noisy_flight_intervals_hold_the_truth_and_are_sharp(bags, vehicle_file):
    result = run_variant(bags, 'noisy', load_vehicle(vehicle_file))
    assert [d.name for d in result.derivatives] == [
        'CL/alpha', 'Cm/alpha', 'Cm/q_hat', 'Cm/elevator']
    assert result.n_samples > 1000
    for d in result.derivatives:
        # Measured 1.000 for all four with sharpness 1.1-1.6 (see the module docstring).
        assert d.coverage >= 0.8, d
        assert d.sharpness <= 4.0, d


@pytest.mark.slow
def test_calibration_table_noisy_and_turbulent(bags, vehicle_file):
    vehicle = load_vehicle(vehicle_file)
    results = [run_variant(bags, v, vehicle) for v in ('noisy', 'turbulent')]
    print(format_table(results))
    turbulent = {d.name: d for d in results[1].derivatives}
    # In turbulence the lift derivative holds; the Cm reference itself is approximate there
    # (gust-driven alpha-dot, see rpv_study), which no sigma of an alpha-dot-free model sees.
    assert turbulent['CL/alpha'].coverage >= 0.8 and turbulent['CL/alpha'].sharpness <= 4.0
    for d in results[1].derivatives:
        assert d.sharpness <= 4.0, d
