"""rosbag2's own test bags (../shared/rosbag2_test_bags, see its PROVENANCE.md): read or refused.

Every bag's stored messages are read and counted against its metadata.yaml, parsed here with
PyYAML (an independent reader); the messages whose types are known (Jazzy types, or the bag's
own definitions) decode to what rosbag2's talker published ('Hello, world! N', N counting up).
fit and replay refuse them in one line naming the state topics they lack; play's choice of what
to publish (no ROS graph needed) skips the types not installed here.
"""

from collections import Counter
from pathlib import Path
import re
import sqlite3

import numpy as np
import pytest
import yaml

from aero_sysid import cli
from aero_sysid.errors import BagError
from aero_sysid.identification.checkpoint import save_model
from aero_sysid.messages.bagio import bag_topics, read_messages
from aero_sysid.messages.topics import TopicNames
from aero_sysid.sampling.sampler import SamplerConfig

from model_factories import fitted_model
from ros_helpers import REPO

SHARED = REPO.parent / 'shared' / 'rosbag2_test_bags'
pytestmark = pytest.mark.skipif(not SHARED.is_dir(),
                                reason=f'{SHARED} is absent (rosbag2 test bags not shared)')
PARAMS = REPO / 'config' / 'rpv.yaml'
WITH_METADATA = sorted(p.name for p in SHARED.iterdir() if (p / 'metadata.yaml').is_file()) \
    if SHARED.is_dir() else []
SINGLE_FILES = ['single_file/only_topics.mcap', 'single_file/topics_and_services.db3']
HELLO = re.compile(r'Hello, world! (\d+)')


def _metadata_counts(bag: Path) -> dict[str, int]:
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {t['topic_metadata']['name']: t['message_count']
            for t in info['topics_with_message_count'] if t['message_count']}


@pytest.mark.parametrize('name', WITH_METADATA)
def test_every_stored_message_is_read_as_metadata_counts_it(name):
    # Covers metadata v4/v5/v7/v8, sqlite3 and mcap, split bags, FILE and MESSAGE zstd
    # compression, and the talker/cdr_test bags whose metadata QoS differs from the storage's.
    bag = SHARED / name
    counts = Counter(t for t, _, _ in read_messages(bag, serialised=True))
    assert counts == _metadata_counts(bag)


def test_single_storage_files_are_read():
    db = SHARED / SINGLE_FILES[1]
    with sqlite3.connect(f'file:{db}?immutable=1', uri=True) as con:   # the truth: SQL counts
        truth = dict(con.execute('SELECT name, count(messages.id) FROM topics JOIN messages '
                                 'ON topics.id = messages.topic_id GROUP BY name'))
    assert Counter(t for t, _, _ in read_messages(db, serialised=True)) == truth
    mcap = SHARED / SINGLE_FILES[0]
    assert set(bag_topics(mcap)) == {'/rosout', '/parameter_events', '/events/write_split'}
    events = [m for _, _, m in read_messages(mcap, topics=['/parameter_events'])]
    assert len(events) == 7 and {e.node for e in events} == {'/introspection_client'}


def test_a_folder_of_storage_files_without_metadata_is_refused_with_the_reason():
    bag = SHARED / 'mcap_split_3_files_no_metadata'
    with pytest.raises(BagError, match=r'no metadata.yaml.*`ros2 bag reindex` writes one\)$'):
        list(read_messages(bag))


@pytest.mark.parametrize('name, topic, numbers', [
    ('v4_sqlite3_talker', '/topic', range(0, 10)),
    ('v4_mcap_talker', '/topic', range(0, 10)),
    ('humble_v5_sqlite3_split_3_files', '/topic', range(10, 62)),
    ('humble_v4_sqlite3_message_compression_zstd', '/topic', range(4084, 4453)),
])
def test_known_types_decode_to_what_the_talker_sent(name, topic, numbers):
    data = [m.data for _, _, m in read_messages(SHARED / name, topics=[topic])]
    assert [int(HELLO.fullmatch(d).group(1)) for d in data] == list(numbers)


def test_file_compressed_bag_decodes_in_order():
    bag = SHARED / 'humble_v4_sqlite3_file_compression_zstd'
    messages = list(read_messages(bag))
    numbers = [int(HELLO.fullmatch(m.data).group(1)) for t, _, m in messages if t == '/topic']
    assert len(numbers) == 383 and numbers == list(range(numbers[0], numbers[0] + 383))
    assert all(m.name for t, _, m in messages if t == '/rosout')   # rcl_interfaces/msg/Log
    stamps = [t for _, t, _ in messages]
    assert stamps == sorted(stamps)


@pytest.mark.parametrize('name', ['iron_v7_mcap_cdr_test', 'iron_v7_sqlite3_cdr_test'])
def test_test_msgs_decode_from_the_bags_own_definitions(name):
    messages = list(read_messages(SHARED / name))
    assert Counter(m.__msgtype__ for _, _, m in messages) == {
        'test_msgs/msg/BasicTypes': 3, 'test_msgs/msg/Arrays': 4}
    # rosbag2's cdr_test fixture: BasicTypes with int32_value 123, Arrays of bools T, F, T.
    assert {m.int32_value for _, _, m in messages if m.__msgtype__.endswith('BasicTypes')} \
        == {123}
    assert all(list(m.bool_values) == [True, False, True]
               for _, _, m in messages if m.__msgtype__.endswith('Arrays'))


@pytest.mark.parametrize('name, topics, message', [
    ('humble_v4_sqlite3_cdr_test', None, 'cannot decode /test_topic: type '
     'test_msgs/msg/BasicTypes is not in the ROS 2 Jazzy types and the bag has no definition'),
    ('jazzy_v8_sqlite3_topics_and_service_events', None, 'cannot decode '
     '/test_service1/_service_event: type test_msgs/srv/BasicTypes_Event is not in'),
    ('jazzy_v8_mcap_topics_and_service_events', None,
     'cannot parse the definition of test_msgs/srv/BasicTypes_Event in the bag on '
     '/test_service1/_service_event'),
])
def test_undecodable_types_are_one_line_naming_type_and_topic(name, topics, message):
    with pytest.raises(BagError, match=re.escape(message)) as info:
        list(read_messages(SHARED / name, topics=topics))
    assert '\n' not in str(info.value)


@pytest.mark.parametrize('name', ['jazzy_v8_mcap_topics_and_service_events',
                                  'jazzy_v8_sqlite3_topics_and_service_events'])
def test_the_other_topics_of_those_bags_still_decode(name):
    strings = [m for _, _, m in read_messages(SHARED / name,
                                              topics=['/test_topic1', '/test_topic2'])]
    assert [m.string_value_default1 for m in strings] == ['Hello world!'] * 2


@pytest.fixture(scope='module')
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('model') / 'model.pt'
    inputs = SamplerConfig(with_coefficients=False).inputs
    x = np.random.default_rng(0).normal(size=(50, len(inputs)))
    save_model(fitted_model(inputs, ('CL', 'CD', 'Cm'), x), path)
    return path


@pytest.mark.parametrize('command', ['fit', 'replay'])
@pytest.mark.parametrize('name', ['v4_mcap_talker', 'iron_v7_sqlite3_cdr_test',
                                  'humble_v4_sqlite3_file_compression_zstd'])
def test_fit_and_replay_refuse_them_naming_what_is_missing(tmp_path, capsys, model, name,
                                                           command):
    bag = SHARED / name
    args = {'fit': ['fit', str(bag), '--vehicle', str(PARAMS), '--model', str(tmp_path / 'm')],
            'replay': ['replay', str(bag), '--vehicle', str(PARAMS), '--model', str(model),
                       '--out', str(tmp_path / 'out')]}[command]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f'{bag}: required topic(s) missing: controls, imu, odom (the bag has: ' in err
    assert ', '.join(sorted(bag_topics(bag))) in err
    assert not (tmp_path / 'out').exists() and not (tmp_path / 'm').exists()


@pytest.mark.parametrize('name, published, skipped', [
    ('v4_sqlite3_talker', {'/topic', '/rosout', '/parameter_events'}, set()),
    ('jazzy_v8_mcap_topics_and_service_events', set(),
     {'/events/write_split', '/test_service1/_service_event', '/test_service2/_service_event',
      '/test_topic1', '/test_topic2'}),
    ('humble_v4_sqlite3_message_compression_zstd', {'/topic', '/rosout', '/parameter_events'},
     set()),
])
def test_play_publishes_the_installed_types_and_skips_the_others(name, published, skipped):
    play = pytest.importorskip('aero_sysid.commands.play')   # needs rclpy's message packages
    bag = SHARED / name
    if not published:
        with pytest.raises(BagError, match='no topic to play: the types of .* not installed'):
            play.play_plan(bag, bag_topics(bag), None, TopicNames())
        return
    plan = play.play_plan(bag, bag_topics(bag), None, TopicNames('/uav1'))
    assert set(plan.publish) == published and set(plan.skipped) == skipped
    assert {name for name, _ in plan.publish.values()} == published   # absolute: no namespace
