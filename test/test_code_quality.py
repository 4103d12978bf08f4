"""Ament-style checks that need no ROS install.

Lint (flake8/pep257 rules via ruff), mypy on the core, package.xml consistency, entry points,
and the README/CI command contract.
"""

import ast
from pathlib import Path
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
ROS_PACKAGES = {'rclpy', 'std_msgs', 'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'diagnostic_msgs',
                'rosgraph_msgs', 'builtin_interfaces', 'rcl_interfaces', 'ament_index_python',
                'rosidl_runtime_py'}


def test_ruff_lint_ament_settings():
    result = subprocess.run([str(BIN / 'ruff'), 'check', '--output-format', 'concise',
                             '--no-cache', 'aero_sysid', 'test', 'setup.py'],
                            cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_on_the_whole_package(tmp_path):
    result = subprocess.run(
        [str(BIN / 'mypy'), '--ignore-missing-imports', '--follow-imports=silent',
         '--cache-dir', str(tmp_path / 'mypy'), '-p', 'aero_sysid'],
        cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_package_xml_declares_every_ros_dependency():
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == 'aero_sysid'
    assert root.find('export/build_type').text == 'ament_python'
    declared = {e.text for e in root if e.tag.endswith('depend')}
    used = set()
    for path in (REPO / 'aero_sysid').rglob('*.py'):
        used |= {m.split('.')[0] for m in _imported_modules(path)} & ROS_PACKAGES
    assert used <= declared, f'imported but not in package.xml: {sorted(used - declared)}'


# Where ROS may be imported: the nodes, the benchmarks of the nodes, and the commands that need a
# ROS graph. Everything else (the core and the offline commands) imports no ROS package.
ROS_FACING = {('nodes',), ('benchmarks',), ('commands', 'play.py'), ('commands', 'record.py'),
              ('commands', 'run_nodes.py'), ('commands', 'bench.py')}


def _imported_modules(path: Path) -> set[str]:
    """Every absolute module an ``import`` at any depth of the file names."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_no_ros_import_outside_the_ros_facing_modules():
    offenders = []
    for path in sorted((REPO / 'aero_sysid').rglob('*.py')):
        rel = path.relative_to(REPO / 'aero_sysid').parts
        if rel[:1] in ROS_FACING or rel[:2] in ROS_FACING:
            continue
        ros = {m for m in _imported_modules(path)
               if m.split('.')[0] in ROS_PACKAGES
               or m.startswith(('aero_sysid.nodes', 'aero_sysid.benchmarks'))}
        if ros:
            offenders.append(f'{"/".join(rel)}: {", ".join(sorted(ros))}')
    assert not offenders, offenders


def test_the_offline_commands_load_no_ros_package():
    """Loaded for real in a fresh interpreter, not only parsed: nothing pulls ROS in."""
    code = ('import sys\n'
            'from aero_sysid import cli\n'
            'from aero_sysid.commands import demo, fit, lift_curve, make_bags, noise_sweep, '
            'replay, rpv_study, simulate\n'
            f'ros = {sorted(ROS_PACKAGES)!r}\n'
            'print(",".join(sorted(m for m in sys.modules if m.split(".")[0] in ros)))\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ''


def test_console_scripts_resolve_to_functions():
    text = (REPO / 'setup.py').read_text()
    scripts = re.findall(r"'([\w-]+) = ([\w.]+):(\w+)'", text)
    assert {name for name, _, _ in scripts} >= {'sampler', 'trainer', 'estimator', 'aero-sysid'}
    for name, module, func in scripts:
        path = REPO / (module.replace('.', '/') + '.py')
        if not path.exists():
            pytest.fail(f'console script {name}: {path} does not exist')
        tree = ast.parse(path.read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == func for n in tree.body), \
            f'console script {name}: {module} has no {func}()'


def test_readme_two_commands_and_ci_runs_the_test_command():
    readme = (REPO / 'README.md').read_text()
    block = re.search(r'```[a-z]*\n(.*?)```', readme, re.S)
    assert block, 'README has no fenced code block'
    lines = [ln for ln in block.group(1).splitlines() if ln.strip()]
    assert lines == ['make demo', 'make test']
    ci = (REPO / '.ci' / 'run').read_text()
    assert re.search(r'^make test$', ci, re.M)


def test_no_command_is_driven_through_a_hand_built_namespace():
    """Commands call the core (replay_bag, write_lift_curve, ...), never another's run(args)."""
    offenders = [f'{path.relative_to(REPO)}:{node.lineno}'
                 for path in sorted((REPO / 'aero_sysid').rglob('*.py'))
                 for node in ast.walk(ast.parse(path.read_text(), str(path)))
                 if isinstance(node, ast.Call) and ast.unparse(node.func) in (
                     'argparse.Namespace', 'Namespace')]
    assert offenders == []
