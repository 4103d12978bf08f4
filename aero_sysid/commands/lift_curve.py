"""``aero-sysid lift-curve``: the paper's lift-curve example (§4.1), table and figures.

Prints the error table, and writes to ``--out`` the figures of CL and ∂CL/∂α against the exact
curve for each training-iteration count (the paper's figures 3 and 4) and the numbers as JSON.
"""

import argparse
import io
import json
from pathlib import Path

from matplotlib.figure import Figure

from aero_sysid.atomic_file import atomic_write_bytes, atomic_write_text
from aero_sysid.errors import AeroSysidError, ConfigError
from aero_sysid.studies.lift_curve import (
    default_config,
    format_table,
    lift_coefficient,
    lift_slope,
    LiftCurveResult,
    result_to_dict,
    run_lift_curve,
    STALL_DEG,
)

FIGURE_CL = 'lift_curve_cl.png'
FIGURE_SLOPE = 'lift_curve_slope.png'
SUMMARY = 'lift_curve.json'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``aero-sysid lift-curve``."""
    parser.add_argument('--out', type=Path, required=True,
                        help='folder for the figures and the JSON summary (created if missing)')
    parser.add_argument('--seed', type=int, default=0, help='training seed (default 0)')
    parser.add_argument('--samples', type=int, default=50,
                        help='training samples on [0, 20] deg (default 50, as in the paper)')


def _figure(result: LiftCurveResult, curves: dict, exact_label: str, ylabel: str,
            with_samples: bool) -> bytes:
    fig = Figure(figsize=(7.0, 4.5), dpi=120)
    ax = fig.add_subplot()
    for label, values in curves.items():
        if label == exact_label or label.startswith('OLS'):
            continue
        ax.plot(result.grid_deg, values, lw=1.2, label=label)
    ax.plot(result.grid_deg, curves[exact_label], 'k--', lw=1.5, label='exact')
    if with_samples:
        ax.plot(result.train_alpha_deg, result.train_cl, 'k.', ms=4, label='training samples')
    ax.axvline(STALL_DEG, color='0.7', lw=0.8)
    ax.set_xlabel('angle of attack α (deg)')
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png')
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    """Run the example; 0 on success."""
    write_lift_curve(args.out, seed=args.seed, samples=args.samples)
    return 0


def write_lift_curve(out: Path, *, seed: int = 0, samples: int = 50) -> list[Path]:
    """Train, print the error table and write the figures and JSON to ``out``; their paths.

    Raises:
        ConfigError: ``out`` is a file, or fewer than 5 samples.
        AeroSysidError: ``out`` cannot be written.
    """
    if out.exists() and not out.is_dir():
        raise ConfigError(f'--out {out} exists and is not a folder')
    if samples < 5:
        raise ConfigError(f'--samples must be >= 5, got {samples}')
    result = run_lift_curve(n_samples=samples, config=default_config(seed))
    print(format_table(result))
    try:
        out.mkdir(parents=True, exist_ok=True)
        cl = {**result.cl, 'exact': lift_coefficient(result.grid_deg)}
        slope = {**result.slope, 'exact': lift_slope(result.grid_deg)}
        atomic_write_bytes(out / FIGURE_CL, _figure(result, cl, 'exact', 'lift coefficient CL',
                                                    True))
        atomic_write_bytes(out / FIGURE_SLOPE, _figure(result, slope, 'exact',
                                                       'lift-curve slope ∂CL/∂α (1/rad)',
                                                       False))
        atomic_write_text(out / SUMMARY, json.dumps(result_to_dict(result), indent=2) + '\n')
    except OSError as exc:
        raise AeroSysidError(f'cannot write to --out {out}: {exc}') from exc
    written = [out / FIGURE_CL, out / FIGURE_SLOPE, out / SUMMARY]
    print(f'wrote {", ".join(map(str, written))}')
    return written
