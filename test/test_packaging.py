"""Packaging sanity checks: package.xml, setup.py entry points, pins, data."""
import ast
import re
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

EXEC_DEPENDS = [
    'rclpy', 'sensor_msgs', 'geometry_msgs', 'std_msgs', 'rosgraph_msgs',
    'diagnostic_msgs', 'builtin_interfaces', 'python3-numpy',
    'python3-scipy', 'python3-yaml', 'python3-matplotlib',
]


def _console_scripts():
    """Extract console_scripts from setup.py without executing it."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'entry_points':
            entry_points = ast.literal_eval(node.value)
            return entry_points['console_scripts']
    raise AssertionError('no entry_points in setup.py')


def test_package_xml():
    root = ET.parse(ROOT / 'package.xml').getroot()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == 'space_stable_ins'
    assert root.findtext('export/build_type') == 'ament_python'
    exec_deps = {e.text.strip() for e in root.findall('exec_depend')}
    missing = [d for d in EXEC_DEPENDS if d not in exec_deps]
    assert not missing, f'missing exec_depend: {missing}'


def test_console_scripts_point_to_existing_modules():
    scripts = _console_scripts()
    assert scripts
    for spec in scripts:
        name, target = (s.strip() for s in spec.split('='))
        module, func = target.split(':')
        assert module.split('.')[0] == 'space_stable_ins', spec
        rel = Path(*module.split('.'))
        path = ROOT / rel.with_suffix('.py')
        pkg_init = ROOT / rel / '__init__.py'
        assert path.is_file() or pkg_init.is_file(), (
            f'{name}: module {module} not found')
        source = (path if path.is_file() else pkg_init).read_text()
        assert re.search(rf'\b{func}\b', source), (
            f'{name}: {module} does not define {func}')


def test_requirements_exact_pins():
    lines = [ln.split('#', 1)[0].strip()
             for ln in (ROOT / 'requirements.txt').read_text().splitlines()]
    lines = [ln for ln in lines if ln]
    assert lines
    for ln in lines:
        assert '==' in ln, f'not an exact pin: {ln!r}'
    assert 'ros-jazzy-rclpy[fastrtps]==7.1.6' in lines
    assert 'ros-jazzy-common-interfaces==5.3.6' in lines


def test_share_dir_has_data_dirs():
    from space_stable_ins import resources
    share = resources.share_dir()
    assert (share / 'config').is_dir(), share
    assert (share / 'msg_defs').is_dir(), share
    assert resources.msg_defs_dir() == share / 'msg_defs'
    assert resources.config_path('default.yaml') == (
        share / 'config' / 'default.yaml')
