"""Where the files shipped with the package are: the source tree, else the ament share folder.

The shipped bags (``bags/``) and the vehicle parameter file (``config/rpv.yaml``) sit next to
the ``aero_sysid`` package in the source tree (``pip install -e .``, running from a checkout); a
colcon install puts them in ``<prefix>/share/aero_sysid/``. The install is found as the ament
index finds it (``get_package_share_directory``): the first prefix on ``AMENT_PREFIX_PATH`` whose
``share/ament_index/resource_index/packages/aero_sysid`` marker exists. That is a file-system
convention, so this module needs no ROS package.
"""

import os
from pathlib import Path
from typing import Optional

from aero_sysid.errors import ConfigError

PACKAGE = 'aero_sysid'
SOURCE_ROOT = Path(__file__).resolve().parent.parent
MARKER = Path('share') / 'ament_index' / 'resource_index' / 'packages' / PACKAGE


def installed_share() -> Optional[Path]:
    """``<prefix>/share/aero_sysid`` of the first ament prefix that has the package, or None."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix and (Path(prefix) / MARKER).is_file():
            return Path(prefix) / 'share' / PACKAGE
    return None


def shipped_path(relative: str) -> Path:
    """The shipped file or folder ``relative`` (e.g. 'bags', 'config/rpv.yaml').

    Raises:
        ConfigError: neither the source tree nor the package's share folder has it.
    """
    candidate = SOURCE_ROOT / relative
    if candidate.exists():
        return candidate
    share = installed_share()
    if share is None:
        raise ConfigError(f'{relative}: not in the source tree {SOURCE_ROOT} and package '
                          f'{PACKAGE} is not on AMENT_PREFIX_PATH (source the colcon install)')
    installed = share / relative
    if not installed.exists():
        raise ConfigError(f'{relative}: not in {SOURCE_ROOT} nor in {share}')
    return installed
