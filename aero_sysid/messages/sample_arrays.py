"""The ``samples`` topic form: one coefficient sample as a 1-D labelled Float64MultiArray.

The label is ``stamp`` followed by the input names and then the coefficient names, e.g.
``stamp,alpha,q_hat,airspeed,elevator,throttle,CL,CD,Cm``; the values are the stamp (s) then
the inputs and coefficients in that order. Input and coefficient names never overlap (see
:mod:`aero_sysid.sampling.samples`), so the label alone says where the inputs end.
"""

from typing import Sequence

import numpy as np

from aero_sysid.errors import InvalidMessage
from aero_sysid.messages.arrays import LabelledArray
from aero_sysid.sampling.samples import ALL_COEFFICIENTS, SampleSet

STAMP = 'stamp'


def sample_array(stamp: float, inputs: np.ndarray, coefficients: np.ndarray,
                 input_names: Sequence[str], coefficient_names: Sequence[str]) -> LabelledArray:
    """One sample (stamp in s, inputs (n_in,), coefficients (n_out,)) as a labelled array."""
    values = np.concatenate([[stamp], np.asarray(inputs, float), np.asarray(coefficients, float)])
    return LabelledArray(values, (STAMP, *input_names, *coefficient_names))


def sample_from_array(array: LabelledArray) -> SampleSet:
    """The one-sample SampleSet a labelled array carries; raises InvalidMessage if malformed."""
    if array.cols is not None or not array.rows or array.rows[0] != STAMP:
        raise InvalidMessage('layout', f'a sample is 1-D and labelled "{STAMP},...", '
                             f'got {",".join(array.rows)!r}')
    names = array.rows[1:]
    n_in = next((i for i, n in enumerate(names) if n in ALL_COEFFICIENTS), len(names))
    input_names, coefficient_names = names[:n_in], names[n_in:]
    if not input_names or not coefficient_names or any(
            n not in ALL_COEFFICIENTS for n in coefficient_names):
        raise InvalidMessage('layout', f'labels {",".join(array.rows)!r} are not '
                             f'"{STAMP}", inputs, then coefficients')
    values = np.asarray(array.values, dtype=float)
    if not np.all(np.isfinite(values)):
        raise InvalidMessage('nan', 'non-finite value in a sample')
    return SampleSet(stamps=values[:1], inputs=values[None, 1:1 + n_in],
                     coefficients=values[None, 1 + n_in:], input_names=tuple(input_names),
                     coefficient_names=tuple(coefficient_names))
