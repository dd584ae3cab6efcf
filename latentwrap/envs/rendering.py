"""Rendering set-up: the headless OpenGL backend dm_control renders with, and the import order
that keeps torch's compiler stack and Mesa from crashing the process.

dm_control (and MuJoCo's Python bindings) fix their OpenGL backend from the
``MUJOCO_GL`` environment variable when they are first imported; ``import shimmy`` already imports
dm_control's renderer and, with EGL, initialises the EGL display (which loads Mesa and its LLVM).
:func:`select_gl_backend` therefore runs before that import: it keeps a ``MUJOCO_GL`` the user
set, else tries ``"egl"`` then ``"osmesa"``, each in a short subprocess that creates one tiny GL
context through dm_control's own code (about a second, once per process). A failed attempt
cannot be undone in-process (PyOpenGL's platform is fixed at its first import), hence the
subprocess. The winner is written to ``os.environ["MUJOCO_GL"]``, so child processes (vector-env
workers) inherit it without probing again. If neither works, ``MUJOCO_GL`` becomes ``"disable"``:
state envs still work, pixel envs raise with the packages to install.

Example:
    >>> preload_torch_compiler()
    >>> gl_backend() is None or isinstance(gl_backend(), str)
    True
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import subprocess
import sys
import warnings

from latentwrap.envs.dmc import DMC_PREFIX

__all__ = [
    "GL_BACKENDS",
    "NO_RENDERER",
    "gl_backend",
    "preload_torch_compiler",
    "prepare_rendering",
    "register_dm_control",
    "select_gl_backend",
]

GL_BACKENDS = ("egl", "osmesa")
"""Backends :func:`select_gl_backend` tries, in order (headless only: no GLFW window)."""

NO_RENDERER = ("off", "disable", "disabled", "false", "0")
"""``MUJOCO_GL`` values that turn rendering off, by dm_control's and MuJoCo's names."""
_PROBE_TIMEOUT_S = 60.0
# Creates one GL context the way dm_control does, then prints the backend it loaded.
_PROBE = (
    "from dm_control import _render\n"
    "ctx = _render.Renderer(8, 8)\n"
    "with ctx.make_current():\n"
    "    pass\n"
    "ctx.free()\n"
    "print(_render.BACKEND)\n"
)
_preloaded = False


def _gl_loaded() -> bool:
    """Whether a GL library may already be in this process (PyOpenGL or dm_control's renderer)."""
    return "OpenGL" in sys.modules or "dm_control._render" in sys.modules


def preload_torch_compiler() -> None:
    """Imports ``torch._dynamo`` (with ``torch._inductor``) and ``triton``, if installed, now.

    Why: with a CUDA build of torch, rendering once (Mesa's GL and its LLVM get loaded) and then
    taking the first Adam step (which imports ``triton``, bundling its own LLVM) segfaulted the
    process, under both EGL and OSMesa; importing torch and triton BEFORE the first render did
    not crash. On torch 2.13 the first ``torch.optim.Adam`` imports ``torch._dynamo`` (828
    modules, ``torch._inductor`` included) and its first step only
    ``torch.profiler._cupti_monitor``; all three are imported here, plus ``triton`` where it is
    installed (CUDA builds), so no compiler stack is loaded after GL. Costs about two seconds
    once per process, which the first optimizer pays anyway.

    Called by :func:`make_pixel_env` and before ``import shimmy`` for ``dm_control/`` ids. If GL
    is already loaded (dm_control or PyOpenGL imported first) and triton is installed, triton is
    NOT imported (that is the crashing order) and a warning says how to fix the order.

    Example:
        >>> preload_torch_compiler()
        >>> import sys
        >>> "torch._dynamo" in sys.modules
        True
    """
    global _preloaded
    if _preloaded:
        return
    _preloaded = True
    import torch  # noqa: F401
    import torch._dynamo  # noqa: F401  (what the first torch.optim.Adam imports)

    try:
        importlib.import_module("torch.profiler._cupti_monitor")  # what its first step imports
    except Exception:  # optional in torch; nothing to guard if absent
        pass
    if importlib.util.find_spec("triton") is None:
        return
    if _gl_loaded():
        warnings.warn(
            "OpenGL was loaded before latentwrap could import triton; with a CUDA build of torch "
            "the first optimizer step may then segfault. Create pixel/dm_control envs through "
            "latentwrap before importing dm_control, shimmy or PyOpenGL yourself, or call "
            "latentwrap.envs.rendering.preload_torch_compiler() first.",
            RuntimeWarning, stacklevel=2,
        )
        return
    try:
        import triton  # noqa: F401
    except Exception:  # a broken triton install is torch's to report, at compile time
        pass


def _probe(backend: str) -> bool:
    env = {**os.environ, "MUJOCO_GL": backend}
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
            timeout=_PROBE_TIMEOUT_S, check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    lines = done.stdout.split()
    return done.returncode == 0 and bool(lines) and lines[-1] == backend


def _has_dm_control() -> bool:
    return importlib.util.find_spec("dm_control") is not None


def select_gl_backend(candidates: tuple[str, ...] = GL_BACKENDS) -> str:
    """Chooses dm_control's/MuJoCo's GL backend by setting ``MUJOCO_GL``, and returns it.

    Must run before dm_control is first imported (``import shimmy`` imports it). In order:

    1. dm_control's renderer already imported: its backend is fixed; returned as is.
    2. ``MUJOCO_GL`` already set (by the user, or inherited from a parent that probed): kept.
    3. dm_control not installed (no ``dmc`` extra): nothing to probe with, so ``MUJOCO_GL``
       stays unset (MuJoCo's own renderer, as Gymnasium's MuJoCo envs use it, chooses) and
       ``"unset"`` is returned.
    4. Else each of ``candidates`` is tried in a subprocess that creates a GL context; the first
       that works is set. If none does, ``"disable"`` is set (rendering raises, state envs work)
       and a ``RuntimeWarning`` names the packages to install.

    Args:
        candidates: Backends to try, in order.

    Returns:
        The backend name (``"egl"``, ``"osmesa"``, ``"disable"``, what the user set, or
        ``"unset"``).
    """
    rendering = sys.modules.get("dm_control._render")
    if rendering is not None:
        return str(rendering.BACKEND)
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if not _has_dm_control():
        return "unset"
    for backend in candidates:
        if _probe(backend):
            os.environ["MUJOCO_GL"] = backend
            return backend
    os.environ["MUJOCO_GL"] = "disable"
    warnings.warn(
        f"no headless OpenGL backend works here (tried {list(candidates)}); rendering is "
        "disabled. Install EGL (apt-get install libegl1 libgl1-mesa-dri) or OSMesa "
        "(apt-get install libosmesa6), or set MUJOCO_GL yourself.",
        RuntimeWarning, stacklevel=2,
    )
    return "disable"


def gl_backend() -> str | None:
    """The GL backend dm_control uses (or will use): its own record once imported, else
    ``MUJOCO_GL`` (``None`` when nothing chose one yet).

    Example:
        >>> isinstance(gl_backend(), (str, type(None)))
        True
    """
    rendering = sys.modules.get("dm_control._render")
    if rendering is not None:
        return str(rendering.BACKEND) if rendering.BACKEND is not None else None
    return os.environ.get("MUJOCO_GL")


def prepare_rendering() -> str:
    """Preloads torch's compiler stack, then selects the GL backend; returns the backend.

    The order matters: see :func:`preload_torch_compiler`.
    """
    preload_torch_compiler()
    return select_gl_backend()


def register_dm_control(env_id: str) -> None:
    """Registers the ``dm_control/`` ids through shimmy, after :func:`prepare_rendering`, if
    ``env_id`` is one of them (other ids: nothing happens).

    ``import shimmy`` imports dm_control, which fixes its GL backend from ``MUJOCO_GL`` and, with
    EGL, loads Mesa right away: the backend is chosen and torch's compiler stack imported first.
    """
    if env_id.startswith(DMC_PREFIX):
        prepare_rendering()
        import shimmy  # noqa: F401  (registers the dm_control/ namespace)
