"""Topic names as ROS 2 resolves them, and the state topics of a recorded bag.

:class:`TopicNames` is what a node does with its names (``--ros-args -r __ns:=NS -r FROM:=TO``):
a relative name ``imu`` is expanded into the namespace (``/uav1/imu``), an absolute ``/imu``
is kept, then the first remap rule whose expanded FROM equals the expanded name replaces it
with its expanded TO. A bag names its topics fully qualified (``ros2 bag record`` writes
``/imu``); a bag topic without the leading slash (older bags, this package's own) is the same
topic at the root (``imu`` is ``/imu``). :func:`state_topics` finds the state topics
(docs/interface.md) a command reads in a bag and checks their types.
"""

import argparse
from dataclasses import dataclass
from pathlib import Path
import re
from typing import Collection, Iterable, Mapping, Optional, Sequence

from aero_sysid.errors import BagError, ConfigError
from aero_sysid.messages.records import MESSAGE_TYPES

# A fully qualified name (rmw rules): '/'-separated tokens of [A-Za-z0-9_] not led by a digit.
_QUALIFIED = re.compile(r'(/[A-Za-z_][A-Za-z0-9_]*)+')
_NAMESPACE_RULE = '__ns'


@dataclass(frozen=True)
class TopicNames:
    """A node's namespace ('/' or '/a/b') and remap rules (FROM, TO), applied in order."""

    namespace: str = '/'
    remaps: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if self.namespace != '/' and not _QUALIFIED.fullmatch(self.namespace):
            raise ConfigError(f'--namespace: {self.namespace!r} is not a valid namespace '
                              f'(/-separated names of letters, digits and _)')
        for source, target in self.remaps:
            self.resolve(source, remap=False)
            self.resolve(target, remap=False)

    @classmethod
    def from_args(cls, namespace: Optional[str] = None,
                  remaps: Sequence[str] = ()) -> 'TopicNames':
        """From ``--namespace NS`` and ``--remap FROM:=TO`` options (``__ns:=NS`` sets NS).

        A relative namespace is taken from the root (``uav1`` is ``/uav1``), as rclpy does.

        Raises:
            ConfigError: a rule is not ``FROM:=TO``, is node-specific, or names an invalid name.
        """
        rules = []
        for rule in remaps:
            source, sep, target = rule.partition(':=')
            if not sep or not source or not target:
                raise ConfigError(f'--remap: {rule!r} is not FROM:=TO')
            if ':' in source:
                raise ConfigError(f'--remap: node-specific rule {rule!r} is not supported '
                                  f'(drop the node name)')
            if source == _NAMESPACE_RULE:
                namespace = target
            elif source.startswith('__'):
                raise ConfigError(f'--remap: {source} is not a topic name')
            else:
                rules.append((source, target))
        ns = '/' + (namespace or '').strip('/')
        return cls(ns, tuple(rules))

    def resolve(self, name: str, *, remap: bool = True) -> str:
        """The fully qualified name of topic ``name`` (relative names go into the namespace)."""
        expanded = name if name.startswith('/') else f'{self.namespace.rstrip("/")}/{name}'
        if not _QUALIFIED.fullmatch(expanded):
            raise ConfigError(f'{name!r} is not a valid topic name (/-separated names of '
                              f'letters, digits and _; ~ and {{}} are not supported)')
        if remap:
            for source, target in self.remaps:
                if self.resolve(source, remap=False) == expanded:
                    return self.resolve(target, remap=False)
        return expanded

    def described(self, name: str) -> str:
        """``name`` for a message: with what it resolves to when that is not plain ``/name``."""
        resolved = self.resolve(name)
        return name if resolved == qualified(name) else f'{name} (as {resolved})'


def qualified(bag_topic: str) -> str:
    """A bag topic's fully qualified name (a name without the leading slash is at the root)."""
    return bag_topic if bag_topic.startswith('/') else '/' + bag_topic


def find_topic(bag: 'str | Path', resolved: str, present: Iterable[str]) -> Optional[str]:
    """The bag topic whose qualified name is ``resolved`` (None: none); BagError if several."""
    matches = sorted(t for t in present if qualified(t) == resolved)
    if len(matches) > 1:
        raise BagError(f'{bag}: topics {" and ".join(matches)} are both {resolved}')
    return matches[0] if matches else None


def state_topics(bag: 'str | Path', present: Mapping[str, str], names: TopicNames,
                 wanted: Mapping[str, str], required: Collection[str]) -> dict[str, str]:
    """Bag topic → kind of each ``wanted`` kind (kind → topic name) found in the bag.

    ``present`` is the bag's topic → message type map. Each kind's name is resolved with
    ``names``; the kinds in ``required`` must be found.

    Raises:
        BagError: a required topic is missing (the line names the bag's topics), or a state
            topic's type is not the interface's type for its kind.
    """
    found: dict[str, str] = {}
    missing = []
    for kind, name in wanted.items():
        topic = find_topic(bag, names.resolve(name), present)
        if topic is None:
            if kind in required:
                missing.append(names.described(name))
            continue
        if present[topic] != MESSAGE_TYPES[kind]:
            raise BagError(f'{bag}: topic {topic} is {present[topic]}, expected '
                           f'{MESSAGE_TYPES[kind]} (the {kind} topic)')
        found[topic] = kind
    if missing:
        raise BagError(f'{bag}: required topic(s) missing: {", ".join(sorted(missing))} '
                       f'(the bag has: {", ".join(sorted(present)) or "no topics"})')
    return found


def add_topic_arguments(parser: argparse.ArgumentParser) -> None:
    """``--namespace NS`` and ``--remap FROM:=TO`` (repeatable), as ``--ros-args`` takes them."""
    parser.add_argument('--namespace', metavar='NS',
                        help='namespace of relative topic names, as -r __ns:=NS (default /)')
    parser.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                        help='remap a topic as -r FROM:=TO does (repeatable; first match wins)')


def topic_names(args: argparse.Namespace) -> TopicNames:
    """The :class:`TopicNames` of the options :func:`add_topic_arguments` added.

    A namespace built in code without them (the demo, the benchmarks) means no namespace and
    no remaps.
    """
    return TopicNames.from_args(getattr(args, 'namespace', None), getattr(args, 'remap', ()))
