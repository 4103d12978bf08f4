"""Student's t tail and Holm's correction against published tables and worked examples."""

import math

import pytest

from aero_sysid.studies.outside_fdm import PairedAcrossFlights, significance_summary
from aero_sysid.studies.significance import holm_adjusted, student_t_sf

# Upper-tail critical values of Student's t as printed in the standard tables (e.g. NIST/SEMATECH
# e-Handbook, table 1.3.6.7.2): P(T > t) for the tabulated dof. The tables round t to three
# decimals, which moves the tail by at most ~5e-5 at these points: the tolerance.
TABLE = [(1, 6.314, 0.05), (1, 12.706, 0.025), (2, 2.920, 0.05), (2, 4.303, 0.025),
         (4, 2.132, 0.05), (5, 2.015, 0.05), (5, 2.571, 0.025), (5, 3.365, 0.01),
         (10, 1.812, 0.05), (10, 2.228, 0.025), (30, 2.457, 0.01)]


@pytest.mark.parametrize('dof, t, tail', TABLE)
def test_student_t_tail_matches_the_printed_table(dof, t, tail):
    assert student_t_sf(t, dof) == pytest.approx(tail, abs=1e-4)


def test_student_t_tail_closed_forms_and_symmetry():
    for t in (0.0, 0.3, 1.0, 2.7, 40.0):
        # dof 1 is Cauchy, dof 2 has its own closed form; both exact to round-off.
        assert student_t_sf(t, 1) == pytest.approx(0.5 - math.atan(t) / math.pi, abs=1e-14)
        assert student_t_sf(t, 2) == pytest.approx(0.5 - t / (2 * math.sqrt(t * t + 2)),
                                                   abs=1e-14)
        for dof in (1, 3, 6, 9):
            assert student_t_sf(-t, dof) == pytest.approx(1.0 - student_t_sf(t, dof), abs=1e-14)
    # Large dof tends to the normal tail, P(Z > 1) = 0.158655, plus the first term of the
    # expansion in 1/dof, φ(t)(t³ + t)/(4 dof) = 0.241971 × 2 / 1600 at t = 1, dof 400; the
    # next term is O(1/dof²), about 1e-6: the tolerance.
    assert student_t_sf(1.0, 400) == pytest.approx(0.158655 + 0.241971 * 2 / 1600, abs=5e-6)
    assert student_t_sf(1.0, 5) == pytest.approx(0.181609, abs=1e-6)    # six flights' chance
    assert student_t_sf(math.inf, 3) == 0.0 and student_t_sf(-math.inf, 3) == 1.0
    assert math.isnan(student_t_sf(math.nan, 3))
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match='dof'):
            student_t_sf(1.0, bad)


def test_holm_adjusted_worked_example():
    # Sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04 -> made
    # non-decreasing: 0.02, 0.03, 0.06, 0.06; returned in the order given.
    assert holm_adjusted([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    adjusted = holm_adjusted([math.nan, 0.2, 0.01, 0.9])
    assert math.isnan(adjusted[0])                  # untested, not counted in the family
    assert adjusted[1:] == pytest.approx([0.4, 0.03, 0.9])
    assert holm_adjusted([0.6, 0.7]) == pytest.approx([1.0, 1.0])    # capped at 1
    assert holm_adjusted([]) == []


def test_paired_flights_significance_and_its_summary():
    # Three figures over six flights, OLS's figure 1.0 on each: the network 0.3 worse with a
    # spread of 0.0894 (t = 0.3 / (0.0894 / √6) = 8.22), the same as OLS, and no better on
    # average (t = 0).
    ols = (1.0,) * 6
    worse = PairedAcrossFlights('x', 'Cl_beta', (1.3, 1.2, 1.4, 1.3, 1.2, 1.4), ols, 6)
    same = PairedAcrossFlights('x', 'Cn_beta', ols, ols, 0)
    even = PairedAcrossFlights('x', 'Cl_p_hat', (0.9, 1.1, 0.9, 1.1, 0.9, 1.1), ols, 3)
    t = 0.3 / (math.sqrt(0.008) / math.sqrt(6))
    assert worse.p_value == pytest.approx(student_t_sf(t, 5), rel=1e-9)
    assert worse.p_value < 1e-3 and worse.loses and worse.differs
    assert even.p_value == pytest.approx(0.5, abs=1e-12) and not even.loses
    assert not same.differs and math.isnan(same.p_value) and same.chance_of_losing == 0.0
    summary = significance_summary([worse, same, even])
    # Two figures differ: 2 × P(t5 > 1) = 0.36 losses expected by chance; the loss survives
    # Holm's correction over the two (2 p < 0.05), and no win does.
    assert 'not OLS on some flight in 2 figures' in summary
    assert 'about 0.4 of them by chance' in summary
    assert f'worse on 1 (x Cl_beta (Holm p {2 * worse.p_value:.3f}); 1 before' in summary
    assert 'better on 0 (none; smallest Holm p' in summary
