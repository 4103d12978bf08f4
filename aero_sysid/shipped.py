"""Where the files shipped with the package are: the source tree, else the ament share folder.

The shipped bags (``bags/``) and the vehicle parameter file (``config/rpv.yaml``) sit next to
the ``aero_sysid`` package in the source tree (``pip install -e .``, running from a checkout); a
colcon install puts them in ``share/aero_sysid/``. ``ament_index_python`` is imported only when
the source tree does not have them, so this module works without ROS.
"""

from pathlib import Path

from aero_sysid.errors import ConfigError

PACKAGE = 'aero_sysid'
SOURCE_ROOT = Path(__file__).resolve().parent.parent


def shipped_path(relative: str) -> Path:
    """The shipped file or folder ``relative`` (e.g. 'bags', 'config/rpv.yaml').

    Raises:
        ConfigError: neither the source tree nor the package's share folder has it.
    """
    candidate = SOURCE_ROOT / relative
    if candidate.exists():
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
    except ImportError:
        raise ConfigError(f'{relative}: not in the source tree {SOURCE_ROOT} and '
                          'ament_index_python is not importable to find the install') from None
    try:
        installed = Path(get_package_share_directory(PACKAGE)) / relative
    except PackageNotFoundError:
        raise ConfigError(f'{relative}: not in the source tree {SOURCE_ROOT} and package '
                          f'{PACKAGE} is not installed (source the colcon install)') from None
    if not installed.exists():
        raise ConfigError(f'{relative}: not in {SOURCE_ROOT} nor in {installed.parent}')
    return installed
