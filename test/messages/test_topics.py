"""Topic names as ROS 2 resolves them (aero_sysid.messages.topics), and state-topic matching.

The expected names are rcl's rules written out by hand (expansion into the namespace, then the
first remap rule whose expanded FROM equals the expanded name, its TO expanded).
"""

import pytest

from aero_sysid.errors import BagError, ConfigError
from aero_sysid.messages.topics import find_topic, qualified, state_topics, TopicNames

STATE = {'imu': 'sensor_msgs/msg/Imu', 'odom': 'nav_msgs/msg/Odometry',
         'controls': 'sensor_msgs/msg/JointState'}


@pytest.mark.parametrize('namespace, remaps, name, expected', [
    (None, [], 'imu', '/imu'),
    (None, [], '/imu', '/imu'),
    ('/uav1', [], 'imu', '/uav1/imu'),
    ('/uav1', [], '/imu', '/imu'),                    # absolute names ignore the namespace
    ('uav1', [], 'imu', '/uav1/imu'),                 # a relative namespace is from the root
    ('/a/b/', [], 'sensors/imu', '/a/b/sensors/imu'),
    (None, ['imu:=/uav1/imu'], 'imu', '/uav1/imu'),
    (None, ['/imu:=/uav1/imu'], 'imu', '/uav1/imu'),  # rules compare expanded names
    ('/uav1', ['imu:=raw_imu'], 'imu', '/uav1/raw_imu'),   # TO is expanded too
    ('/uav1', ['/imu:=/x'], 'imu', '/uav1/imu'),      # /imu is not /uav1/imu
    (None, ['imu:=/a', 'imu:=/b'], 'imu', '/a'),      # the first matching rule wins
    (None, ['__ns:=/uav2'], 'imu', '/uav2/imu'),      # -r __ns:= sets the namespace
    ('/uav1', ['__ns:=/uav2'], 'imu', '/uav2/imu'),
    (None, ['odom:=/x'], 'imu', '/imu'),
])
def test_names_resolve_as_rcl_does(namespace, remaps, name, expected):
    assert TopicNames.from_args(namespace, remaps).resolve(name) == expected


@pytest.mark.parametrize('namespace, remaps, message', [
    ('/uav 1', [], 'not a valid namespace'),
    ('/1uav', [], 'not a valid namespace'),
    (None, ['imu=/x'], 'is not FROM:=TO'),
    (None, ['imu:='], 'is not FROM:=TO'),
    (None, ['node:imu:=/x'], 'node-specific rule'),
    (None, ['__node:=x'], '__node is not a topic name'),
    (None, ['imu:=/a//b'], 'not a valid topic name'),
    (None, ['~/imu:=/x'], 'not a valid topic name'),
])
def test_bad_options_are_one_config_error(namespace, remaps, message):
    with pytest.raises(ConfigError, match=message):
        TopicNames.from_args(namespace, remaps)


def test_bag_topics_without_the_slash_are_at_the_root():
    assert qualified('imu') == qualified('/imu') == '/imu'
    assert find_topic('b', '/imu', ['imu', '/odom']) == 'imu'
    assert find_topic('b', '/imu', ['/imu']) == '/imu'
    assert find_topic('b', '/uav1/imu', ['/imu', 'imu_raw']) is None
    with pytest.raises(BagError, match='topics /imu and imu are both /imu'):
        find_topic('b', '/imu', ['imu', '/imu'])


@pytest.mark.parametrize('present, names, expected', [
    ({'imu': STATE['imu'], 'odom': STATE['odom']}, TopicNames(), {'imu': 'imu', 'odom': 'odom'}),
    ({'/imu': STATE['imu'], '/odom': STATE['odom'], '/rosout': 'rcl_interfaces/msg/Log'},
     TopicNames(), {'/imu': 'imu', '/odom': 'odom'}),
    ({'/uav1/imu': STATE['imu'], '/uav1/odom': STATE['odom'], '/imu': 'x/msg/Y'},
     TopicNames('/uav1'), {'/uav1/imu': 'imu', '/uav1/odom': 'odom'}),
    ({'/raw': STATE['imu'], '/odom': STATE['odom']},
     TopicNames.from_args(None, ['imu:=/raw']), {'/raw': 'imu', '/odom': 'odom'}),
])
def test_state_topics_are_found_by_resolved_name(present, names, expected):
    assert state_topics('b', present, names, {'imu': 'imu', 'odom': 'odom'},
                        ('imu', 'odom')) == expected


def test_a_missing_topic_names_what_the_bag_has():
    present = {'/imu': STATE['imu'], '/odom': STATE['odom']}
    names = TopicNames.from_args(None, ['imu:=/uav1/imu'])
    with pytest.raises(BagError, match=r'^b: required topic\(s\) missing: imu \(as /uav1/imu\) '
                                       r'\(the bag has: /imu, /odom\)$'):
        state_topics('b', present, names, {'imu': 'imu', 'odom': 'odom'}, ('imu', 'odom'))
    # An optional kind that is absent is simply not read.
    assert state_topics('b', present, TopicNames(), {'imu': 'imu', 'thrust': 'thrust'},
                        ('imu',)) == {'/imu': 'imu'}


def test_a_state_topic_of_another_type_is_refused_not_decoded():
    present = {'/imu': STATE['odom'], '/odom': STATE['odom']}
    with pytest.raises(BagError, match=r'^b: topic /imu is nav_msgs/msg/Odometry, expected '
                                       r'sensor_msgs/msg/Imu \(the imu topic\)$'):
        state_topics('b', present, TopicNames(), {'imu': 'imu', 'odom': 'odom'}, ('imu',))
