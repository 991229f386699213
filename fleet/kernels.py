"""The compiled hot loops (fleet/_kernels.c), or None when they are not built or not wanted.

Every kernel has a numpy reference in the module that uses it; the tests require the two to
agree. Set TCR_PURE_NUMPY=1 to run on the references alone (the benchmark reports both).
"""

from __future__ import annotations

import os
from types import ModuleType

kernels: ModuleType | None
if os.environ.get("TCR_PURE_NUMPY", "") not in ("", "0"):
    kernels = None
else:
    try:
        from fleet import _kernels as kernels
    except ImportError:  # a source tree that was never built: numpy references only
        kernels = None
