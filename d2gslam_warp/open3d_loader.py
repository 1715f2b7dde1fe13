"""open3d, imported only where it is used (meshes, their scores, the odometry peer).

``import open3d`` fails in two ways: the package is missing (ImportError), or its native library
cannot load because a system library is missing (OSError; on Debian and Ubuntu open3d needs
libusb: ``apt-get install -y libusb-1.0-0``). Both become one :class:`InputError` that says what to
install, instead of a traceback.
"""

from types import ModuleType

from d2gslam_warp.errors import InputError

LIBUSB_HINT = "on Debian/Ubuntu: apt-get install -y libusb-1.0-0"
"""What to install when open3d's native library cannot load."""


def import_open3d() -> ModuleType:
    """The ``open3d`` module.

    Raises:
        InputError: open3d is not installed, or is installed but cannot load (the message names
            the missing library and the package to install).
    """
    try:
        import open3d
    except ImportError as exc:
        raise InputError(f"open3d is not installed ({exc}); pip install open3d") from None
    except OSError as exc:
        raise InputError(f"open3d is installed but cannot load: {exc} ({LIBUSB_HINT})") from None
    return open3d
