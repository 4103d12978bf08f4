"""The noise sweep: the RPV comparison at 0×, 1×, 2× and 4× the realistic sensor noise.

The calm-air baseline and validation flights (the ``*_noisy`` scenarios of
:mod:`aero_sysid.sim.scenarios`, same seeds: the same manoeuvres and the same error realisation,
scaled) are simulated again at each noise factor, written as bags to a temporary folder and
compared exactly as :func:`aero_sysid.studies.rpv_study.run_variant` compares the shipped flights;
0× is the ``clean`` variant and 1× the ``noisy`` one.
"""

from dataclasses import replace
import math
from pathlib import Path
import tempfile
from typing import Any, Optional, Sequence

from aero_sysid.errors import ConfigError
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.scenarios import scenario
from aero_sysid.studies.rpv_study import (
    ASSESSED,
    compare,
    DEFAULT,
    key,
    METHODS,
    Progress,
    StudyConfig,
    StudyResult,
)
from aero_sysid.studies.seed_spread import nrms_difference_standard_error

FACTORS = (0.0, 1.0, 2.0, 4.0)
FLIGHTS = ('baseline', 'validation')       # scenarios <flight>_noisy, at each factor
COEFFICIENTS = ('CL', 'CD', 'Cm')


def label(factor: float) -> str:
    """A noise factor as a name: '0x', '1x', '2.5x'."""
    return f'{factor:g}x'


def write_flights(vehicle: Vehicle, factor: float, folder: Path) -> dict[str, Path]:
    """Simulate the baseline and validation flights at ``factor`` × realistic noise.

    The bags are written as ``folder/<flight>_<factor>x``; returns flight → bag path.
    """
    out = {}
    for flight in FLIGHTS:
        record = replace(scenario(f'{flight}_noisy'), noise=f'{factor:g}').fly(vehicle)
        out[flight] = write_bag(record, folder / f'{flight}_{label(factor)}')
    return out


def run_noise_sweep(vehicle: Vehicle, config: StudyConfig = DEFAULT,
                    factors: Sequence[float] = FACTORS, *,
                    progress: Optional[Progress] = None) -> list[StudyResult]:
    """The comparison at each noise factor, in the order given (one result per factor).

    Raises:
        ConfigError: a factor that is negative or not finite.
    """
    bad = [f for f in factors if not (math.isfinite(f) and f >= 0)]
    if bad or not factors:
        raise ConfigError(f'noise factors must be finite and >= 0, got {list(factors)}')
    results = []
    for factor in factors:
        with tempfile.TemporaryDirectory(prefix='aero_sysid_sweep_') as folder:
            if progress is not None:
                progress(f'{label(factor)}: simulating the baseline and validation flights')
            bags = write_flights(vehicle, factor, Path(folder))
            results.append(compare(label(factor), [bags['baseline']], [bags['validation']],
                                   vehicle, config, progress=progress))
    return results


def metrics(result: StudyResult, method: str) -> dict[str, float]:
    """'nrms_<coefficient>' and each derivative key's linear-region error, on validation."""
    scores = result.validation.scores[method]
    out = {f'nrms_{c}': scores.nrms[c] for c in COEFFICIENTS}
    out.update({key(c, n): scores.linear[key(c, n)] for c, n in ASSESSED})
    return out


def series(results: Sequence[StudyResult]) -> dict[str, dict[str, list[float]]]:
    """The figure's values: method → metric → one value per factor."""
    out: dict[str, dict[str, list[float]]] = {}
    for method in METHODS:
        rows = [metrics(r, method) for r in results]
        out[method] = {m: [row[m] for row in rows] for m in rows[0]}
    return out


def format_table(factors: Sequence[float], results: Sequence[StudyResult]) -> str:
    """Fixed-width table: per factor and method, NRMS and derivative errors."""
    names = list(metrics(results[0], 'network'))
    lines = ['Validation flight; NRMS at the true state, derivatives: median relative error',
             f'{"noise":<6} {"method":<8}' + ''.join(f' {n:>11}' for n in names)]
    for factor, result in zip(factors, results):
        for method in METHODS:
            row = metrics(result, method)
            lines.append(f'{label(factor):<6} {method:<8}'
                         + ''.join(f' {row[n]:11.4f}' for n in names))
    return '\n'.join(lines)


def to_dict(factors: Sequence[float], results: Sequence[StudyResult]) -> dict[str, Any]:
    """JSON-able summary: per factor, the comparison's summary.

    Each factor's ``nrms_difference_standard_error`` holds, per coefficient, the standard error
    of network − OLS NRMS on the validation flight (:mod:`aero_sysid.studies.seed_spread`).
    """
    out = {}
    for f, r in zip(factors, results):
        out[label(f)] = r.to_dict()
        out[label(f)]['nrms_difference_standard_error'] = {
            c: nrms_difference_standard_error(r.validation, c) for c in COEFFICIENTS}
    return {'factors': list(factors),
            'flights': {f: f'{f}_noisy scenario at each factor' for f in FLIGHTS},
            'results': out}
