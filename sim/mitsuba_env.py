"""Start Mitsuba 3 safely: pick libLLVM, check Dr.Jit's LLVM version, choose a variant.

SYNOPSIS::

    from sim.mitsuba_env import mitsuba
    mi = mitsuba()            # imports mitsuba, sets the variant once, returns the module
    mi.variant()              # 'llvm_ad_rgb' (or 'scalar_rgb' with a warning)

Dr.Jit's LLVM backend loads ``libLLVM`` at run time. LLVM 15 and 16 abort the
process at the first render ("LLVM ERROR: Cannot select ... fminimum"); LLVM 19
works. :data:`LLVM_LIBRARY` is therefore put into ``DRJIT_LIBLLVM_PATH`` (when
that is unset and the file exists) *before* Dr.Jit is imported, and the version
Dr.Jit reports is checked before any render. Importing this module does not
import Mitsuba; :func:`mitsuba` does, on first use. See ``docs/rendering.md``.
"""

from __future__ import annotations

import os
import sys
import warnings

from calib.errors import RenderError

#: Debian/Ubuntu package ``libllvm19``.
LLVM_LIBRARY = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
#: LLVM major versions known to abort Dr.Jit 1.5 at the first kernel launch.
BAD_LLVM_MAJORS = (15, 16)
#: Variants tried in order; the scalar one is the slow fallback.
DEFAULT_VARIANTS = ("llvm_ad_rgb", "llvm_ad_mono")
FALLBACK_VARIANT = "scalar_rgb"
FIX_HINT = (f"install LLVM 19 ('apt-get install -y libllvm19') and set "
            f"DRJIT_LIBLLVM_PATH={LLVM_LIBRARY} before starting Python")

_state: dict = {}


class RendererWarning(UserWarning):
    """The renderer runs, but slower or differently than it should."""


def configure_llvm_path() -> str | None:
    """Point ``DRJIT_LIBLLVM_PATH`` at LLVM 19 if unset and present; return the path in use."""
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(LLVM_LIBRARY):
        if "drjit" not in sys.modules:    # too late once Dr.Jit has loaded its backend
            os.environ["DRJIT_LIBLLVM_PATH"] = LLVM_LIBRARY
    return os.environ.get("DRJIT_LIBLLVM_PATH")


def llvm_version() -> tuple[int, int, int] | None:
    """LLVM version Dr.Jit loaded, or None when its LLVM backend is unavailable."""
    configure_llvm_path()
    import drjit as dr
    if not dr.has_backend(dr.JitBackend.LLVM):
        return None
    v = tuple(int(x) for x in dr.detail.llvm_version())
    return None if v[0] < 0 else v


def llvm_problem() -> str | None:
    """Why the LLVM variants cannot be used here (one line), or None when they can."""
    v = llvm_version()
    if v is None:
        return f"Dr.Jit found no usable libLLVM; {FIX_HINT}"
    if v[0] in BAD_LLVM_MAJORS:
        return (f"Dr.Jit loaded LLVM {v[0]}.{v[1]}.{v[2]}, which aborts the process at the "
                f"first render; {FIX_HINT}")
    return None


def choose_variant(requested: str | None = None) -> str:
    """Variant to use: ``requested`` (checked), else the first LLVM variant, else scalar.

    Raises
    ------
    RenderError
        If ``requested`` is not a compiled variant, or is an LLVM variant that
        cannot run here (the message says how to fix it).
    """
    configure_llvm_path()
    import mitsuba as mi
    available = mi.variants()
    if requested is not None:
        if requested not in available:
            raise RenderError(f"unknown Mitsuba variant {requested!r}; available: "
                              f"{', '.join(available)}")
        if requested.startswith("llvm_") and (why := llvm_problem()) is not None:
            raise RenderError(why)
        if requested.startswith("cuda_"):
            import drjit as dr
            if not dr.has_backend(dr.JitBackend.CUDA):
                raise RenderError(f"variant {requested!r} needs a CUDA GPU, none found")
        return requested
    why = llvm_problem()
    if why is None:
        for v in DEFAULT_VARIANTS:
            if v in available:
                return v
        why = "Mitsuba has no llvm_ad_rgb / llvm_ad_mono variant"
    warnings.warn(f"falling back to the slow {FALLBACK_VARIANT} variant: {why}",
                  RendererWarning, stacklevel=2)
    return FALLBACK_VARIANT


def mitsuba(variant: str | None = None):
    """Import Mitsuba with a checked variant and return the module.

    The first call fixes the variant for the process (Python plugins are
    registered per variant); a later call asking for another variant switches
    to it. ``variant=None`` keeps the current one or chooses the default.
    """
    current = _state.get("variant")
    if current is not None and (variant is None or variant == current):
        return _state["mi"]
    chosen = choose_variant(variant)
    import mitsuba as mi
    mi.set_variant(chosen)
    _state["variant"] = chosen
    _state["mi"] = mi
    return mi


def current_variant() -> str:
    """The variant :func:`mitsuba` set (choosing the default if none yet)."""
    return mitsuba().variant()


def thread_count() -> int:
    """Number of render threads Dr.Jit uses (part of what makes renders repeatable)."""
    configure_llvm_path()
    import drjit as dr
    return int(dr.thread_count())


def versions() -> dict:
    """Versions of the rendering stack, for manifests and cache keys."""
    configure_llvm_path()
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    v = llvm_version()
    return {"mitsuba": mi.__version__, "drjit": dr.__version__, "numpy": np.__version__,
            "llvm": None if v is None else ".".join(map(str, v)),
            "python": sys.version.split()[0]}
