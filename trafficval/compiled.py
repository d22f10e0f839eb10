"""What the compiled (numba) functions of the package share.

Compiled functions live beside the definitions they must equal (the quantisers in
:mod:`trafficval.spaces`, the simulator's parts in :mod:`trafficval.sim`, the learner's
step in :mod:`trafficval.rl.kernels`); the composed loops are
:func:`trafficval.sim.kernels.step` and :func:`trafficval.rl.episode.run_episode`.
They are compiled on first use and cached on disk beside their module (numba's
``cache=True``; ``NUMBA_CACHE_DIR`` moves the cache), so only the first run after an
install or upgrade pays the compilation (~10-20 s on a 2-core machine). A cached
function does not notice edits of the jitted functions it calls from other files
(numba keys the cache by the function's own file): after editing a part, remove the
package's ``__pycache__`` folders (or touch the composing modules).

numba's parallel loops (``prange``) lose stores made in the loop body through a named
tuple's field, or through arrays taken from a tuple built in the same function (numba
0.6x; ``tests/test_jaakkola.py`` and ``tests/test_sim_kernels.py`` would see it). The
parallel functions here therefore either do all the loop's work in a called function
(:func:`trafficval.sim.kernels.step_ring`, which may rebuild named tuples from plain
ones), or take a named tuple *argument* and read its fields into local arrays before the
loop (:func:`trafficval.rl.kernels.observe_step`).
"""

from __future__ import annotations

import threading

PARALLEL_LOCK = threading.Lock()
"""Held around every call of a ``parallel=True`` kernel: numba's fallback threading
layer (workqueue) aborts the process if two Python threads launch parallel kernels at
once, and a simulator or learner may well be driven from threads."""
