"""The one parameter-file reader: rcl's type rules and precedence, bounds, one-line refusals.

The truth for types and precedence is rcl's own YAML parser, reached through rclpy (a context
initialised with ``--params-file``): the reader must type every value as it does.
"""

import os
from pathlib import Path
import time

import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.parameters import (
    load_vehicle,
    MAX_FILE_BYTES,
    node_values,
    ParameterSpec,
    read_parameter_file,
    VEHICLE_SPECS,
)

SCALARS = {'a': '18e-1', 'b': '28', 'c': '1e3', 'd': 'yes', 'e': 'on', 'f': '0x10', 'g': '.5',
           'h': '1.', 'i': '.inf', 'j': '-.Inf', 'jj': '.NaN', 'k': '1_000', 'l': '"28"',
           'm': 'Yes', 'n': '017', 'o': '+5',
           'p': '-1.5e+3', 'q': '[1.0, 2.5]', 's': 'True', 't': 'y', 'u': '1e', 'v': '0b11',
           'w': 'Off', 'z': '1.5.2', 'aa': '-0x10', 'bb': '08', 'cc': "'on'", 'dd': '[a, b]'}


def _file(tmp_path: Path, text: str, name: str = 'p.yaml') -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _rcl_overrides(path: Path, node: str, *extra: str) -> dict:
    """What rcl gives the node ``node`` from the file: {name: value}."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path), *extra], context=context)
    try:
        n = Node(node, context=context)
        try:
            return {k: v.value for k, v in n._parameter_overrides.items()}
        finally:
            n.destroy_node()
    finally:
        rclpy.shutdown(context=context)


@pytest.mark.ros
def test_every_scalar_is_typed_as_rcl_types_it(tmp_path):
    body = ''.join(f'    {k}: {v}\n' for k, v in SCALARS.items())
    path = _file(tmp_path, '/**:\n  ros__parameters:\n' + body)
    ours = read_parameter_file(path)['/**']['ros__parameters']
    theirs = _rcl_overrides(path, 'x')
    assert set(ours) == set(theirs)
    for key, value in theirs.items():
        # exact: both parse the same decimal text with the C library's rules (strtod/strtol)
        same = ours[key] == value or (value != value and ours[key] != ours[key])   # nan
        assert type(ours[key]) is type(value) and same, (key, SCALARS[key])


@pytest.mark.ros
def test_precedence_is_the_wildcard_then_the_node_section_as_rclpy_applies_it(tmp_path):
    path = _file(tmp_path, '/**:\n  ros__parameters:\n    a: 1.0\n    b: 2.0\n'
                           'other:\n  ros__parameters:\n    b: 9.0\n'
                           'est:\n  ros__parameters:\n    b: 3.0\n    c: 4.0\n')
    specs = [ParameterSpec(n, 0.0, n) for n in 'abc']
    assert node_values(path, 'est', specs) == _rcl_overrides(path, 'est')
    assert node_values(path, 'est', specs) == {'a': 1.0, 'b': 3.0, 'c': 4.0}
    assert node_values(path, '', specs) == {'a': 1.0, 'b': 2.0, 'c': 0.0}


@pytest.mark.ros
def test_the_shipped_file_never_masks_a_command_line_override(vehicle_file):
    # -p ranks with /**: it wins over every value the shipped file sets, on every node.
    for node in ('sampler', 'trainer', 'estimator', 'controller', 'lateral_controller'):
        got = _rcl_overrides(vehicle_file, node, '-p', 'training.learning_rate:=0.5',
                             '-p', 'vehicle.mass:=30.0', '-p', 'checkpoint:=x.pt')
        assert got['training.learning_rate'] == 0.5 and got['vehicle.mass'] == 30.0
        assert got['checkpoint'] == 'x.pt'
    assert set(read_parameter_file(vehicle_file)) == {'/**'}


def test_an_integer_is_a_double_and_a_yaml_11_float_is_a_double(tmp_path):
    path = _file(tmp_path, '/**:\n  ros__parameters:\n    vehicle:\n      mass: 28\n'
                           '      ixx: 2.6\n      iyy: 4.1\n      izz: 6.3\n      ixz: 0.15\n'
                           '      wing_area: 18e-1\n      chord: 0.48\n      span: 3.8\n')
    v = load_vehicle(path)
    assert v.mass == 28.0 and isinstance(v.mass, float) and v.wing_area == 1.8


@pytest.mark.parametrize('text, match', [
    ('/**:\n  ros__parameters:\n    vehicle:\n      mass: heavy\n',
     r'vehicle.mass: expected a double, got string "heavy"'),
    ('/**:\n  ros__parameters:\n    vehicle:\n      mass: [1.0, 2]\n',
     r'vehicle.mass: a list must hold one type'),
    ('/**:\n  ros__parameters:\n    vehicle: &v\n      mass: *v\n', 'recursive alias'),
    ('/**:\n  ros__parameters:\n    vehicle:\n      mass:\n', r'vehicle.mass: no value'),
    ('/**:\n  ros__parameters:\n    vehicle: {mass: 1.0\n', r'line \d+: not valid YAML'),
    ('- 1\n- 2\n', 'not a ROS 2 parameter file'),
    ('/**:\n  ros__parameters:\n    vehicle:\n      mass: 28.0\n', 'vehicle.ixx'),
])
def test_a_malformed_file_is_one_line_naming_file_and_key(tmp_path, text, match):
    path = _file(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as info:
        load_vehicle(path)
    assert str(path) in str(info.value) and '\n' not in str(info.value)


def test_latin1_text_names_the_line(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_bytes(b'# caf\xe9\n/**:\n  ros__parameters: {}\n')
    with pytest.raises(ConfigError, match=r'line 1: not UTF-8 text \(byte 0xe9\)'):
        read_parameter_file(path)


def test_an_alias_bomb_is_refused(tmp_path):
    lines = ['a0: &a0 [x, x, x, x, x, x, x, x, x, x]']
    lines += [f'a{i}: &a{i} [' + ', '.join([f'*a{i - 1}'] * 10) + ']' for i in range(1, 8)]
    path = _file(tmp_path, '/**:\n  ros__parameters:\n' + ''.join(f'    {x}\n' for x in lines))
    with pytest.raises(ConfigError, match='more than 100000 values'):
        read_parameter_file(path)


def test_no_unbounded_read(tmp_path):
    big = tmp_path / 'big.yaml'
    with open(big, 'wb') as f:
        f.truncate(MAX_FILE_BYTES + 1)   # sparse: no time spent writing it
    with pytest.raises(ConfigError, match='more than the limit of 1048576'):
        read_parameter_file(big)
    with pytest.raises(ConfigError, match='not a regular file'):
        read_parameter_file('/dev/zero')
    fifo = tmp_path / 'fifo'
    os.mkfifo(fifo)
    started = time.monotonic()
    with pytest.raises(ConfigError, match='not a regular file'):
        read_parameter_file(fifo)   # would block for ever if it were opened for reading
    assert time.monotonic() - started < 5.0   # a guard against a hang, not a speed claim
    with pytest.raises(ConfigError, match='parameter file not found'):
        read_parameter_file(tmp_path / 'missing.yaml')
    with pytest.raises(ConfigError, match='Is a directory'):
        read_parameter_file(tmp_path)


def test_spec_types_and_ranges_name_the_parameter():
    spec = ParameterSpec('window', 9, 'samples', minimum=3)
    assert spec.kind == 'integer'
    assert spec.problem(spec.coerce(2)) == 'window: must be >= 3, got 2'
    with pytest.raises(ConfigError, match='window: expected an integer, got double 9.5'):
        spec.coerce(9.5)
    with pytest.raises(ConfigError, match='expected a double, got bool True'):
        VEHICLE_SPECS[0].coerce(True)
