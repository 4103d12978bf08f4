"""Benchmark results: figures with targets, the terminal table, the JSON document, profiles.

A :class:`Figure` is one measured number under a dotted JSON key (``single_sample_us.jacfwd``),
with its unit, an optional :class:`Target` and a note (usually the ratio to its alternative).
A measurement that could not be made is recorded as an error and its figures stay NaN (``null``
in the JSON), marked ``n/a`` in the table rather than dropped.
"""

import cProfile
from dataclasses import dataclass, field
import io
import json
import math
from pathlib import Path
import pstats
from typing import Any, Callable, Optional


@dataclass(frozen=True)
class Target:
    """``value <op> limit`` with op '<=' or '>='."""

    op: str
    limit: float

    def __post_init__(self) -> None:
        if self.op not in ('<=', '>='):
            raise ValueError(f'target operator must be <= or >=, got {self.op!r}')

    def met(self, value: float) -> bool:
        """Whether ``value`` meets the target (NaN never does)."""
        if not math.isfinite(value):
            return False
        return value <= self.limit if self.op == '<=' else value >= self.limit

    def __str__(self) -> str:
        return f'{self.op} {format_number(self.limit)}'


def at_most(limit: float) -> Target:
    """Target ``value <= limit``."""
    return Target('<=', limit)


def at_least(limit: float) -> Target:
    """Target ``value >= limit``."""
    return Target('>=', limit)


@dataclass
class Figure:
    """One measured number; ``profile`` is the file of the profile written when it missed."""

    key: str
    label: str
    value: float
    unit: str
    target: Optional[Target] = None
    note: str = ''
    profile: Optional[Path] = None

    @property
    def status(self) -> str:
        """'PASS', 'MISS', 'n/a' (not measured) or '' (no target)."""
        if not math.isfinite(self.value):
            return 'n/a'
        if self.target is None:
            return ''
        return 'PASS' if self.target.met(self.value) else 'MISS'


def format_number(value: float) -> str:
    """A compact human form: 3 significant digits, thousands grouped, 'n/a' for NaN."""
    if not math.isfinite(value):
        return 'n/a'
    magnitude = abs(value)
    if magnitude >= 1e4:
        return f'{value:,.0f}'
    if magnitude >= 100 or value == int(value):
        return f'{value:.0f}' if magnitude >= 100 else f'{value:g}'
    return f'{value:.3g}'


def ratio(numerator: float, denominator: float) -> float:
    """Return numerator / denominator, NaN when either is not a positive finite number."""
    if not (math.isfinite(numerator) and math.isfinite(denominator)) or denominator <= 0:
        return math.nan
    return numerator / denominator


@dataclass
class Report:
    """Figures in measurement order, per-group errors and extra JSON detail."""

    figures: list[Figure] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)

    def add(self, key: str, label: str, value: float, unit: str,
            target: Optional[Target] = None, note: str = '') -> Figure:
        """Record one figure (value converted to float; None becomes NaN)."""
        fig = Figure(key, label, math.nan if value is None else float(value), unit, target, note)
        self.figures.append(fig)
        return fig

    def missed(self, prefix: str = '') -> list[Figure]:
        """Figures whose key starts with ``prefix`` and that missed their target."""
        return [f for f in self.figures if f.key.startswith(prefix) and f.status == 'MISS']

    def passed_all(self) -> bool:
        """Whether every figure with a target passed and no measurement failed."""
        return not self.errors and all(f.status in ('PASS', '') for f in self.figures)

    def to_json(self) -> dict[str, Any]:
        """The JSON document: every figure at its dotted key, then targets, errors, details."""
        doc: dict[str, Any] = {}
        for fig in self.figures:
            node = doc
            *parents, leaf = fig.key.split('.')
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = fig.value if math.isfinite(fig.value) else None
        doc['targets'] = {
            f.key: {'target': str(f.target), 'status': f.status, 'unit': f.unit,
                    **({'profile': str(f.profile)} if f.profile else {})}
            for f in self.figures if f.target is not None}
        doc['errors'] = dict(self.errors)
        doc['details'] = jsonable(self.details)
        return doc

    def write_json(self, path: Path) -> None:
        """Write :meth:`to_json` to ``path`` (NaN written as null)."""
        path.write_text(json.dumps(self.to_json(), indent=2, allow_nan=False) + '\n')

    def table(self) -> str:
        """The terminal table: label, value, unit, target, PASS/MISS, note; then errors."""
        rows = [('figure', 'value', 'unit', 'target', 'status', 'note')]
        for f in self.figures:
            note = f.note + (f'  profile: {f.profile}' if f.profile else '')
            rows.append((f.label, format_number(f.value), f.unit,
                         str(f.target) if f.target else '', f.status, note))
        widths = [max(len(r[i]) for r in rows) for i in range(5)]
        lines = []
        for n, r in enumerate(rows):
            cells = [r[0].ljust(widths[0]), r[1].rjust(widths[1]), r[2].ljust(widths[2]),
                     r[3].ljust(widths[3]), r[4].ljust(widths[4]), r[5]]
            lines.append('  '.join(cells).rstrip())
            if n == 0:
                lines.append('-' * len(lines[0]))
        for group, text in self.errors.items():
            lines.append(f'not measured: {group}: {text}')
        return '\n'.join(lines)


def jsonable(value: Any) -> Any:
    """``value`` with tuples as lists, numpy scalars as numbers and NaN/inf as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, 'item') and callable(value.item):      # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_profile(fn: Callable[[], object], path: Path, *, top: int = 25) -> Path:
    """Run ``fn`` once under cProfile; write the top entries by cumulative and own time."""
    profiler = cProfile.Profile()
    profiler.runcall(fn)
    out = io.StringIO()
    stats = pstats.Stats(profiler, stream=out)
    stats.strip_dirs()
    out.write(f'# {path.stem}: top {top} by cumulative time\n')
    stats.sort_stats('cumulative').print_stats(top)
    out.write(f'# {path.stem}: top {top} by own time\n')
    stats.sort_stats('tottime').print_stats(top)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(out.getvalue())
    return path
