"""Importing MuJoCo and MJX for the 3D backend.

MJX 3.17 tries its optional Warp backend at import and prints "Failed to import warp: ..." and
"Failed to import mujoco_warp: ..." to stdout when Warp is not installed (it is not needed here:
tdyn runs MJX's JAX implementation). `load()` imports MJX with stdout captured and passes every
other line through, so only those two known lines are dropped; warnings are left alone.
"""

from __future__ import annotations

import contextlib
import io
import sys

OPTIONAL_BACKEND_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")
INSTALL_HINT = "the 3D backend needs MuJoCo MJX: pip install 'tdyn[mjx]' (mujoco and mujoco-mjx)"


def load():
    """(mujoco, mujoco.mjx), imported once; ImportError with the install line when missing."""
    if "mujoco.mjx" in sys.modules:
        import mujoco
        from mujoco import mjx

        return mujoco, mjx
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            import mujoco
            from mujoco import mjx
    except ImportError as err:
        raise ImportError(f"{INSTALL_HINT} ({err})") from err
    finally:
        kept = [line for line in captured.getvalue().splitlines() if not line.startswith(OPTIONAL_BACKEND_LINES)]
        if kept:
            print("\n".join(kept))
    return mujoco, mjx
