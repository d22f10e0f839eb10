"""What the compiled (numba) kernels of :mod:`trafficval.sim.kernels` and
:mod:`trafficval.rl.kernels` share.

Kernels are compiled on first use and cached on disk beside their module (numba's
``cache=True``; ``NUMBA_CACHE_DIR`` moves the cache), so only the first run after an
install or upgrade pays the compilation (~10-20 s on a 2-core machine). A cached
function does not notice edits of the jitted functions it calls from other files
(numba keys the cache by the function's own file): :mod:`trafficval.rl.episode`
calls both kernel modules and says what to do.
"""

from __future__ import annotations

import threading

PARALLEL_LOCK = threading.Lock()
"""Held around every call of a ``parallel=True`` kernel: numba's fallback threading
layer (workqueue) aborts the process if two Python threads launch parallel kernels at
once, and a simulator or learner may well be driven from threads."""
