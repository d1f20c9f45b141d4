"""woolview: find the skirting line on wool fleeces.

A before and an after photograph of a fleece are registered non-rigidly
(before -> after); wool of the before photo whose mapped position falls outside
the after fleece was removed, and the boundary is the skirting line.

>>> from woolview import load_pair, register          # doctest: +SKIP
>>> result = register(load_pair("00_00.png", "00_02.png"), "sparse")
"""

from __future__ import annotations

from ._lazy import lazy_getattr

__version__ = "0.1.0"

_LAZY = {
    "register": "woolview.pipeline",
    "fit": "woolview.fitting",
    "RegistrationResult": "woolview.fitting",
    "load_pair": "woolview.io.images",
    "preset": "woolview.core.config",
    "RegistrationConfig": "woolview.core.config",
    "Matches": "woolview.core.types",
    "ImagePair": "woolview.core.types",
    "CancelToken": "woolview.core.progress",
}

__all__ = sorted(_LAZY) + ["__version__"]

__getattr__ = lazy_getattr(__name__, _LAZY)
