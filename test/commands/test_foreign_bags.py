"""fit, replay and play on bags laid out as ``ros2 bag record`` writes them (made here, rosbags).

One analytic flight is written several ways: topics ``imu`` (this package's bags), ``/imu`` (the
recorder's fully qualified names) and ``/uav1/imu`` (a namespaced vehicle, read with
``--namespace /uav1`` or with ``--remap``); sqlite3 and mcap; metadata versions 8 and 9; zstd
message, file and chunk compression; ``record -a`` extras (``/rosout``, ``/parameter_events``,
``/events/write_split``) and a vendor type no typestore has, its mcap schema encoded ros2msg,
ros2idl or 'unknown' (what rosbag2 writes without a definition); metadata QoS unlike the
storage's. The samples, the model fit trains and the estimates replay writes must be IDENTICAL
to those of the plain bag: the layout changes nothing but names.
"""

from pathlib import Path
import shutil
import sqlite3
from typing import Any, Callable, Optional

import numpy as np
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

from aero_sysid import cli
from aero_sysid.errors import BagError, ConfigError
from aero_sysid.identification.checkpoint import load_model
from aero_sysid.messages.bagio import bag_topics, read_messages, TYPESTORE
from aero_sysid.messages.topics import TopicNames
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig

from flight_messages import AnalyticFlight
from ros_helpers import REPO

PARAMS = REPO / 'config' / 'rpv.yaml'
PERIODS = {'imu': 0.01, 'odom': 0.01, 'controls': 0.01, 'thrust': 0.01}
DURATION = 3.0   # s
SECRET = 'vendor_msgs/msg/Secret'              # a type no typestore and no rclpy has
SECRET_MSG = 'int32 code\nstring note\n'
SECRET_IDL = ('=' * 80 + '\nIDL: vendor_msgs/msg/Secret\n'
              'module vendor_msgs { module msg { struct Secret { int32 code; string note; }; }; };'
              '\n')
RIHS = 'RIHS01_' + '0' * 64
COMPRESSION = {'message': CompressionMode.MESSAGE, 'file': CompressionMode.FILE,
               'chunks': CompressionMode.STORAGE}
UAV1 = ['--remap', 'imu:=/uav1/imu', '--remap', 'odom:=/uav1/odom',
        '--remap', '/controls:=/uav1/controls', '--remap', 'thrust:=/uav1/thrust']

# layout -> (storage, topic prefix, metadata version, compression, extras, secret schema,
#            command-line topic options)
LAYOUTS: dict[str, tuple[str, str, int, Optional[str], bool, Optional[str], list[str]]] = {
    'plain': ('mcap', '', 9, None, False, None, []),
    'qualified_sqlite3_v8_message_zstd': ('sqlite3', '/', 8, 'message', True, 'ros2msg', []),
    'qualified_mcap_unknown_schema': ('mcap', '/', 9, 'chunks', True, 'unknown', []),
    'namespaced_mcap_idl_schema': ('mcap', '/uav1/', 9, 'message', True, 'ros2idl',
                                   ['--namespace', '/uav1']),
    'namespaced_sqlite3_file_zstd': ('sqlite3', '/uav1/', 9, 'file', True, 'ros2msg',
                                     ['--remap', '__ns:=/uav1']),
    'remapped_mcap_v8': ('mcap', '/uav1/', 8, None, True, 'ros2msg', UAV1),
}


def _secret_store() -> Any:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(SECRET_MSG, SECRET))
    return store


def write_bag(out: Path, storage: str, rename: Callable[[str], str], *, version: int = 9,
              compression: Optional[str] = None, extras: bool = False,
              secret_schema: Optional[str] = None) -> Path:
    """The analytic flight's state topics under ``rename(kind)``, as rosbags writes them."""
    records = [(t, rename(kind), msg.__msgtype__, TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
               for kind, t, msg in AnalyticFlight().messages(PERIODS, DURATION)]
    topics = {rename(kind): None for kind in PERIODS}
    if extras:
        t_log = TYPESTORE.types
        for i in range(5):   # /rosout as every node logs (rcl_interfaces/msg/Log)
            log = t_log['rcl_interfaces/msg/Log'](
                stamp=t_log['builtin_interfaces/msg/Time'](sec=1 + i, nanosec=0), level=20,
                name='recorder', msg=f'log {i}', file='x.cpp', function='f', line=i)
            records.append(((1 + i) * 10**9, '/rosout', 'rcl_interfaces/msg/Log',
                            TYPESTORE.serialize_cdr(log, 'rcl_interfaces/msg/Log')))
        topics.update({'/rosout': None, '/parameter_events': None, '/events/write_split': None})
    if secret_schema:
        store = _secret_store()
        for i in range(4):
            msg = store.types[SECRET](code=i, note='n' * i)
            records.append((10**9 + i * 5 * 10**8 + 1, '/vendor/secret', SECRET,
                            store.serialize_cdr(msg, SECRET)))
        topics['/vendor/secret'] = None
    records.sort(key=lambda r: r[0])
    writer = Writer(out, version=version,
                    storage_plugin={'mcap': StoragePlugin.MCAP,
                                    'sqlite3': StoragePlugin.SQLITE3}[storage])
    if compression:
        writer.set_compression(COMPRESSION[compression], CompressionFormat.ZSTD)
    with writer:
        types = {topic: msgtype for _, topic, msgtype, _ in records}
        types.update({'/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
                      '/events/write_split': 'rosbag2_interfaces/msg/WriteSplitEvent'})
        conns = {}
        for topic in topics:
            if types[topic] == SECRET:
                msgdef = SECRET_IDL if secret_schema == 'ros2idl' else SECRET_MSG
                conns[topic] = writer.add_connection(topic, SECRET, msgdef=msgdef, rihs01=RIHS)
            else:
                conns[topic] = writer.add_connection(topic, types[topic], typestore=TYPESTORE)
        for t, topic, _, data in records:
            writer.write(conns[topic], t, data)
    if secret_schema == 'unknown':
        _label_schema_unknown(out)
    return out


def _label_schema_unknown(bag: Path) -> None:
    """Relabel the Secret schema's encoding 'ros2msg' as 'unknown' (the same length)."""
    name = SECRET.encode()
    old = len(name).to_bytes(4, 'little') + name + (7).to_bytes(4, 'little') + b'ros2msg'
    for path in bag.glob('*.mcap'):
        data = path.read_bytes()
        assert data.count(old) >= 1     # in the data section and the summary
        path.write_bytes(data.replace(old, old[:-7] + b'unknown'))


def _mismatch_qos(bag: Path) -> None:
    """Give metadata.yaml's first state topic a QoS the storage does not have (as rosbag2 can)."""
    meta = bag / 'metadata.yaml'
    text = meta.read_text()
    assert 'offered_qos_profiles: []' in text
    meta.write_text(text.replace('offered_qos_profiles: []', 'offered_qos_profiles:\n'
                                 '      - history: keep_last\n        depth: 7\n'
                                 '        reliability: reliable\n        durability: volatile\n'
                                 '        deadline: {sec: 0, nsec: 0}\n'
                                 '        lifespan: {sec: 0, nsec: 0}\n'
                                 '        liveliness: automatic\n'
                                 '        liveliness_lease_duration: {sec: 0, nsec: 0}\n'
                                 '        avoid_ros_namespace_conventions: false', 1))


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('foreign')
    out = {}
    for name, (storage, prefix, version, compression, extras, secret, _) in LAYOUTS.items():
        out[name] = write_bag(root / name, storage, lambda kind, p=prefix: p + kind,
                              version=version, compression=compression, extras=extras,
                              secret_schema=secret)
    _mismatch_qos(out['qualified_mcap_unknown_schema'])
    return out


def _names(layout: str) -> TopicNames:
    args = LAYOUTS[layout][-1]
    namespace = args[1] if args[:1] == ['--namespace'] else None
    return TopicNames.from_args(namespace, args[1::2] if args[:1] == ['--remap'] else [])


def test_the_layouts_are_what_the_recorder_writes(bags):
    assert set(bag_topics(bags['plain'])) == set(PERIODS)
    assert set(bag_topics(bags['namespaced_mcap_idl_schema'])) == {
        '/uav1/imu', '/uav1/odom', '/uav1/controls', '/uav1/thrust', '/rosout',
        '/parameter_events', '/events/write_split', '/vendor/secret'}
    meta = (bags['qualified_sqlite3_v8_message_zstd'] / 'metadata.yaml').read_text()
    assert 'version: 8' in meta and 'compression_mode: message' in meta
    assert 'compression_mode: file' in (bags['namespaced_sqlite3_file_zstd']
                                        / 'metadata.yaml').read_text()


@pytest.mark.parametrize('layout', [k for k in LAYOUTS if k != 'plain'])
def test_samples_are_identical_whatever_the_layout(bags, layout):
    vehicle = load_vehicle(PARAMS)
    reference = sample_bag(bags['plain'], vehicle, SamplerConfig())
    samples = sample_bag(bags[layout], vehicle, SamplerConfig(), names=_names(layout))
    assert len(reference) > 250
    np.testing.assert_array_equal(samples.stamps, reference.stamps)      # exact: same bytes in
    np.testing.assert_array_equal(samples.inputs, reference.inputs)
    np.testing.assert_array_equal(samples.coefficients, reference.coefficients)


@pytest.fixture(scope='module')
def fitted(bags, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('models')
    out = {}
    for layout in ('plain', 'qualified_mcap_unknown_schema', 'namespaced_sqlite3_file_zstd',
                   'remapped_mcap_v8'):
        out[layout] = root / f'{layout}.pt'
        assert cli.main(['fit', str(bags[layout]), '--vehicle', str(PARAMS), '--model',
                         str(out[layout]), '--hidden', '3', '--ensemble', '1', '--epochs', '3',
                         '--seed', '2', *LAYOUTS[layout][-1]]) == 0
    return out


def test_fit_trains_the_same_model_whatever_the_layout(fitted):
    x = np.random.default_rng(1).normal(size=(20, 5))
    reference = load_model(fitted['plain']).evaluate(x)
    for layout, path in fitted.items():
        got = load_model(path).evaluate(x)
        # exact: the same samples and seed train the same weights in this process
        np.testing.assert_array_equal(got[0], reference[0], err_msg=layout)
        np.testing.assert_array_equal(got[1], reference[1], err_msg=layout)


@pytest.mark.parametrize('layout', ['qualified_sqlite3_v8_message_zstd',
                                    'namespaced_mcap_idl_schema', 'remapped_mcap_v8'])
def test_replay_writes_the_same_estimates_whatever_the_layout(bags, fitted, tmp_path, layout):
    outputs = {}
    for name in ('plain', layout):
        out = tmp_path / name
        assert cli.main(['replay', str(bags[name]), '--vehicle', str(PARAMS), '--model',
                         str(fitted['plain']), '--out', str(out), *LAYOUTS[name][-1]]) == 0
        outputs[name] = [(t, ns, bytes(d)) for t, ns, d in read_messages(out, serialised=True)]
    assert len(outputs['plain']) > 3 * 250
    assert outputs[layout] == outputs['plain']


def test_the_vendor_type_reads_from_its_definition_or_is_refused_alone(bags):
    for layout in ('qualified_sqlite3_v8_message_zstd', 'namespaced_mcap_idl_schema'):
        secrets = [m for _, _, m in read_messages(bags[layout], topics=['/vendor/secret'])]
        assert [(m.code, m.note) for m in secrets] == [(i, 'n' * i) for i in range(4)]
    unknown = bags['qualified_mcap_unknown_schema']
    with pytest.raises(BagError, match='cannot decode /vendor/secret: type vendor_msgs/msg/'
                                       'Secret is not in the ROS 2 Jazzy types and the bag '
                                       'has no definition of it'):
        list(read_messages(unknown))
    assert len([1 for t, _, _ in read_messages(unknown, topics=['/vendor/secret'],
                                               serialised=True)]) == 4
    logs = [m.msg for _, _, m in read_messages(unknown, topics=['/rosout'])]
    assert logs == [f'log {i}' for i in range(5)]


def _one_line(capsys: pytest.CaptureFixture, expected: str) -> None:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err


@pytest.mark.parametrize('command', ['fit', 'replay'])
def test_a_remap_to_a_topic_the_bag_lacks_names_the_topics_it_has(bags, fitted, tmp_path,
                                                                  capsys, command):
    bag = bags['plain']
    args = (['fit', str(bag), '--model', str(tmp_path / 'm')] if command == 'fit' else
            ['replay', str(bag), '--model', str(fitted['plain']), '--out', str(tmp_path / 'o')])
    assert cli.main([*args, '--vehicle', str(PARAMS), '--remap', 'imu:=/uav1/imu']) == 2
    _one_line(capsys, f'{bag}: required topic(s) missing: imu (as /uav1/imu) '
                      f'(the bag has: controls, imu, odom, thrust)')
    assert cli.main([*args, '--vehicle', str(PARAMS), '--namespace', '/uav2']) == 2
    _one_line(capsys, 'missing: controls (as /uav2/controls), imu (as /uav2/imu), '
                      'odom (as /uav2/odom)')
    assert not (tmp_path / 'm').exists() and not (tmp_path / 'o').exists()


@pytest.mark.parametrize('command', ['fit', 'replay'])
def test_a_state_topic_of_the_wrong_type_is_one_line_never_decoded(bags, fitted, tmp_path,
                                                                   capsys, command):
    # The odometry written on imu, imu on odom: names right, types wrong.
    swap = {'imu': 'odom', 'odom': 'imu'}
    bag = tmp_path / 'swapped'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns: dict[str, Any] = {}
        for kind, t, msg in AnalyticFlight().messages(PERIODS, 1.0):
            topic = '/' + swap.get(kind, kind)
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=TYPESTORE)
            writer.write(conns[topic], t, TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
    args = (['fit', str(bag), '--model', str(tmp_path / 'm')] if command == 'fit' else
            ['replay', str(bag), '--model', str(fitted['plain']), '--out', str(tmp_path / 'o')])
    assert cli.main([*args, '--vehicle', str(PARAMS)]) == 2
    _one_line(capsys, f'{bag}: topic /imu is nav_msgs/msg/Odometry, expected '
                      f'sensor_msgs/msg/Imu (the imu topic)')
    assert not (tmp_path / 'm').exists() and not (tmp_path / 'o').exists()


def test_a_count_unlike_metadata_is_an_error_not_a_quiet_success(bags, tmp_path):
    bag = tmp_path / 'stale'
    shutil.copytree(bags['qualified_sqlite3_v8_message_zstd'], bag)
    meta = bag / 'metadata.yaml'
    n_imu = round(DURATION / PERIODS['imu'])
    text = meta.read_text()
    assert f'message_count: {n_imu}\n' in text
    meta.write_text(text.replace(f'message_count: {n_imu}\n',
                                 f'message_count: {n_imu + 1}\n', 1))
    with pytest.raises(BagError, match=rf'truncated or corrupt \(messages read fall short of '
                                       rf'metadata.yaml: /\w+ {n_imu} of {n_imu + 1}\)'):
        sample_bag(bag, load_vehicle(PARAMS), SamplerConfig())
    meta.write_text(text.replace(f'message_count: {n_imu}\n',
                                 f'message_count: {n_imu - 1}\n', 1))
    with pytest.raises(BagError, match=rf'metadata.yaml is stale .*{n_imu} for {n_imu - 1}'):
        list(read_messages(bag))


def test_play_skips_uninstalled_types_and_names_topics_as_a_node_would(bags):
    play = pytest.importorskip('aero_sysid.commands.play')   # needs rclpy's message packages
    bag = bags['namespaced_mcap_idl_schema']
    plan = play.play_plan(bag, bag_topics(bag), None, TopicNames())
    assert set(plan.skipped) == {'/vendor/secret', '/events/write_split'}
    assert set(plan.publish) == {'/uav1/imu', '/uav1/odom', '/uav1/controls', '/uav1/thrust',
                                 '/rosout', '/parameter_events'}
    # A relative bag topic goes into the namespace; a remap renames an absolute one.
    plain = bags['plain']
    plan = play.play_plan(plain, bag_topics(plain), ['/imu', 'odom'],
                          TopicNames.from_args('/uav1', ['odom:=/vehicle/odometry']))
    assert {t: name for t, (name, _) in plan.publish.items()} == {
        'imu': '/uav1/imu', 'odom': '/vehicle/odometry'}
    with pytest.raises(ConfigError, match=r'topic\(s\) not in the bag: /nope \(the bag has: '
                                        r'controls, imu, odom, thrust\)'):
        play.play_plan(plain, bag_topics(plain), ['nope'], TopicNames())


def test_a_sqlite3_definition_encoded_unknown_is_refused_naming_it(tmp_path):
    # rosbags 0.11 cannot open such a .db3 at all (docs/bags.md): one line with the way out.
    bag = write_bag(tmp_path / 'unknown_db3', 'sqlite3', lambda kind: '/' + kind)
    with sqlite3.connect(next(bag.glob('*.db3'))) as con:
        con.execute("UPDATE message_definitions SET encoding = 'unknown' "
                    "WHERE topic_type = 'sensor_msgs/msg/Imu'")
    with pytest.raises(BagError, match=r"cannot open bag \(message definition encoding "
                                       r"'unknown' is not read by rosbags in sqlite3; "
                                       r'`ros2 bag convert` it to mcap\)$'):
        bag_topics(bag)
