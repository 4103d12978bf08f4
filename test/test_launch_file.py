"""The launch file names real executables and parameter files of the colcon-built package.

There is no `launch` package here, so this checks the XML statically against setup.py and the
install tree; `ros2 launch aero_sysid aero_sysid.launch.xml` is for a full Jazzy install.
"""

from pathlib import Path
import re
import xml.etree.ElementTree as ET

import pytest

from ros_helpers import colcon_build, REPO

LAUNCH = REPO / 'launch' / 'aero_sysid.launch.xml'
FIND_SHARE = re.compile(r'\$\(find-pkg-share (\w+)\)')


@pytest.fixture(scope='module')
def prefix(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return colcon_build(tmp_path_factory.mktemp('colcon'))


def _entry_points() -> set[str]:
    return set(re.findall(r"'([\w-]+) = [\w.]+:\w+'", (REPO / 'setup.py').read_text()))


def _resolve(text: str, root: ET.Element, prefix: Path) -> str:
    """Substitute $(var NAME) with the arg default and $(find-pkg-share pkg) with the install."""
    defaults = {a.get('name'): a.get('default') for a in root.iter('arg')}
    text = re.sub(r'\$\(var (\w+)\)', lambda m: defaults[m.group(1)], text)
    return FIND_SHARE.sub(lambda m: str(prefix / 'share' / m.group(1)), text)


def test_launch_file_is_installed(prefix):
    installed = prefix / 'share' / 'aero_sysid' / 'launch' / LAUNCH.name
    assert installed.read_bytes() == LAUNCH.read_bytes()


def test_every_node_names_an_entry_point_and_an_installed_executable(prefix):
    root = ET.parse(LAUNCH).getroot()
    nodes = list(root.iter('node'))
    assert {n.get('exec') for n in nodes} == {'sampler', 'trainer', 'estimator'}
    for node in nodes:
        assert node.get('pkg') == 'aero_sysid'
        assert node.get('exec') in _entry_points()
        exe = prefix / 'lib' / 'aero_sysid' / node.get('exec')
        assert exe.is_file() and exe.stat().st_mode & 0o111, exe


def test_every_parameter_file_exists_in_the_install_share(prefix):
    root = ET.parse(LAUNCH).getroot()
    files = [_resolve(p.get('from'), root, prefix) for p in root.iter('param') if p.get('from')]
    assert len(files) == 3
    for f in files:
        assert Path(f).is_file(), f
        assert Path(f).read_bytes() == (REPO / 'config' / Path(f).name).read_bytes()


def test_args_used_are_declared():
    text = LAUNCH.read_text()
    declared = {a.get('name') for a in ET.parse(LAUNCH).getroot().iter('arg')}
    assert set(re.findall(r'\$\(var (\w+)\)', text)) == declared


def test_the_sros2_policy_is_well_formed_and_grants_every_node_its_topics(repo_root):
    """docs/sros2/aero_sysid_policy.xml: one enclave per node, each allowed its state topics."""
    import xml.etree.ElementTree as ET

    root = ET.parse(repo_root / 'docs' / 'sros2' / 'aero_sysid_policy.xml').getroot()
    assert root.tag == 'policy' and root.get('version') == '0.2.0'
    profiles = {p.get('node'): p for p in root.iter('profile')}
    assert set(profiles) == {'sampler', 'trainer', 'estimator', 'controller',
                             'lateral_controller'}
    from aero_sysid.nodes.state_input import STATE_TYPES

    state = set(STATE_TYPES)   # under Enforce an unlisted subscription fails the node's start
    for node in ('sampler', 'estimator', 'controller', 'lateral_controller'):
        allowed = {t.text for ts in profiles[node].iter('topics')
                   if ts.get('subscribe') == 'ALLOW' for t in ts}
        assert state <= allowed, node
    def published(node: str) -> set:
        return {t.text for ts in profiles[node].iter('topics')
                if ts.get('publish') == 'ALLOW' for t in ts}
    assert 'model' in published('trainer')
    from aero_sysid.estimation.replay import OUTPUT_TOPICS  # what the estimator publishes

    assert set(OUTPUT_TOPICS) <= published('estimator')
