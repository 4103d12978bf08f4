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


def test_mypy_on_core(tmp_path):
    result = subprocess.run(
        [str(BIN / 'mypy'), '--ignore-missing-imports', '--follow-imports=silent',
         '--cache-dir', str(tmp_path / 'mypy'), '--exclude', 'aero_sysid/nodes/',
         '--exclude', 'aero_sysid/commands/', '-p', 'aero_sysid'],
        cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def _imported_top_levels(path: Path, module_level_only: bool = False) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in (tree.body if module_level_only else ast.walk(tree)):
        if isinstance(node, ast.Import):
            names.update(a.name.split('.')[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split('.')[0])
    return names


def test_package_xml_declares_every_ros_dependency():
    root = ET.parse(REPO / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == 'aero_sysid'
    assert root.find('export/build_type').text == 'ament_python'
    declared = {e.text for e in root if e.tag.endswith('depend')}
    used = set()
    for path in (REPO / 'aero_sysid').rglob('*.py'):
        used |= _imported_top_levels(path) & ROS_PACKAGES
    assert used <= declared, f'imported but not in package.xml: {sorted(used - declared)}'


def test_core_imports_no_rclpy():
    """The core is plain Python: only nodes/ and the ROS-facing commands import ROS at load."""
    ros_facing = {'nodes', 'commands'}
    offenders = []
    for path in (REPO / 'aero_sysid').rglob('*.py'):
        rel = path.relative_to(REPO / 'aero_sysid')
        if rel.parts[0] in ros_facing:
            continue
        if _imported_top_levels(path, True) & {'rclpy', 'std_msgs', 'sensor_msgs', 'nav_msgs'}:
            offenders.append(str(rel))
    assert not offenders, f'core modules importing ROS: {offenders}'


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
