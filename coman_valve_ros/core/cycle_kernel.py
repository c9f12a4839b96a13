"""The compiled numeric core of the two 1 kHz cycles: the impedance planner's and the manipulation CLIK step.

One shared library, built by ``setup.py`` next to this module from three plain C files, loaded with ctypes (no
Python headers, no extra dependency). Pure module (no rclpy).

* ``_cycle_kernel.c`` (:meth:`ImpedancePlanner.cycle <coman_valve_ros.core.impedance.ImpedancePlanner.cycle>`):
  Eq. (1)/(5), Eqs. (7)-(8) and the realized stiffness with its fit error for both arms in one call.
* ``_clik_kernel.c`` (:meth:`PhaseMotion.step <coman_valve_ros.manipulation.motion.PhaseMotion.step>`): forward
  kinematics, clamped singularity-robust CLIK and integration of both arms in one call.
* ``_sense_kernel.c`` (:meth:`ImpedanceLoop.cycle <coman_valve_ros.manipulation.impedance_loop.ImpedanceLoop.cycle>`):
  hand kinematics, the F/T wrench re-expressed at the hands and the safety checks (force filter, efforts).
  ``_chain.h`` holds the arm chain kinematics it shares with ``_clik_kernel.c``.

If the library is missing (a checkout that was not built, a platform without a C compiler) :func:`load`
returns None and both run their numpy reference paths (``impedance.py``, ``motion.py``): same results, two to
ten times the time per cycle. :data:`UNAVAILABLE_REASON` then says why; the planner's and the motion's
``backend`` attributes say which path runs, and the benchmarks print it.
"""
from __future__ import annotations

import ctypes
import importlib.machinery
import importlib.util
import os
from pathlib import Path

import numpy as np

#: doubles in the kernel's output block: k [2,7], d [2,7], D_des [2,6,6], K_real [2,6,6], err2 [2]
OUT_SIZE = 2 * 7 + 2 * 7 + 2 * 36 + 2 * 36 + 2

_MODULE = 'coman_valve_ros.core._cycle_kernel'
#: values of the ``backend`` settings: the kernel if built ('auto'), the kernel or an error ('c'), numpy
BACKENDS = ('auto', 'c', 'numpy')
UNAVAILABLE_REASON: str | None = None
_lib: ctypes.CDLL | None = None
_loaded = False


def library_path() -> Path | None:
    """Path of the built shared library (``_cycle_kernel<EXT_SUFFIX>``, next to this file or wherever the
    editable install's finder maps the module), or None."""
    try:
        spec = importlib.util.find_spec(_MODULE)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin and os.path.isfile(spec.origin):
        return Path(spec.origin)
    here = Path(__file__).resolve().parent
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = here / f'_cycle_kernel{suffix}'
        if p.is_file():
            return p
    return None


def load() -> ctypes._CFuncPtr | None:
    """The kernel function ``cvr_impedance_cycle`` with its argument types set, or None (see the module doc).
    :func:`load_realized_point` gives the library's second function.

    ``COMAN_VALVE_NO_KERNEL=1`` in the environment forces the numpy path (for comparisons).
    """
    global _lib, _loaded, UNAVAILABLE_REASON
    if _loaded:
        return None if _lib is None else _lib.cvr_impedance_cycle
    _loaded = True
    if os.environ.get('COMAN_VALVE_NO_KERNEL', '') not in ('', '0'):
        UNAVAILABLE_REASON = 'disabled by COMAN_VALVE_NO_KERNEL'
        return None
    path = library_path()
    if path is None:
        UNAVAILABLE_REASON = (f'{_MODULE} is not built (run `make setup`, `pip install -e .` or colcon build); '
                              'using the numpy path')
        return None
    try:
        lib = ctypes.CDLL(str(path))
        fn = lib.cvr_impedance_cycle
    except (OSError, AttributeError) as exc:
        UNAVAILABLE_REASON = f'cannot load {path}: {exc}; using the numpy path'
        return None
    p, lng = ctypes.c_void_p, ctypes.c_long
    fn.argtypes = [p, p, lng, lng, lng, p, p, p, p, p, p, p]
    fn.restype = ctypes.c_int
    lib.cvr_realized_point.argtypes = [ctypes.c_int, p, p, p, p, p, p, p, p, p]
    lib.cvr_realized_point.restype = ctypes.c_int
    lib.cvr_realized_start.argtypes = [ctypes.c_int, p, p, p, p, p, p, p, p, p]
    lib.cvr_realized_start.restype = ctypes.c_int
    lib.cvr_clik_step.argtypes = [p, p, p, p, ctypes.c_double, p, p]
    lib.cvr_clik_step.restype = ctypes.c_int
    lib.cvr_chain_fk.argtypes = [p, p, p]
    lib.cvr_chain_fk.restype = None
    lib.cvr_sample_targets.argtypes = [p, ctypes.c_double, p]
    lib.cvr_sample_targets.restype = ctypes.c_int
    d, i = ctypes.c_double, ctypes.c_int
    lib.cvr_planner_sense.argtypes = [p, p, i, p, p, p, i, lng, d, d, p, p, p, p, p, p]
    lib.cvr_planner_sense.restype = ctypes.c_int
    _lib = lib
    return fn


def load_realized_point() -> ctypes._CFuncPtr | None:
    """``cvr_realized_point`` (the realized fit evaluated at given compliances, with its KKT test), or None."""
    return None if load() is None else _lib.cvr_realized_point  # type: ignore[union-attr]


def load_realized_start() -> ctypes._CFuncPtr | None:
    """``cvr_realized_start`` (the realized fit's restart from the better of the paper's solution and the
    previous one), or None."""
    return None if load() is None else _lib.cvr_realized_start  # type: ignore[union-attr]


def load_clik_step() -> ctypes._CFuncPtr | None:
    """``cvr_clik_step`` (one streaming CLIK step of both arms, see ``_clik_kernel.c``), or None."""
    return None if load() is None else _lib.cvr_clik_step  # type: ignore[union-attr]


def load_sample_targets() -> ctypes._CFuncPtr | None:
    """``cvr_sample_targets`` (both hands' targets of a quintic or rigid-arc timeline segment), or None."""
    return None if load() is None else _lib.cvr_sample_targets  # type: ignore[union-attr]


def load_chain_fk() -> ctypes._CFuncPtr | None:
    """``cvr_chain_fk`` (the CLIK kernel's forward kinematics and Jacobians of both arm chains), or None."""
    return None if load() is None else _lib.cvr_chain_fk  # type: ignore[union-attr]


def load_planner_sense() -> ctypes._CFuncPtr | None:
    """``cvr_planner_sense`` (the impedance loop's kinematics, wrench re-expression and safety checks of both
    arms, see ``_sense_kernel.c``), or None."""
    return None if load() is None else _lib.cvr_planner_sense  # type: ignore[union-attr]


#: doubles per arm chain in the CLIK kernel's input: rot0 [7,3,3], pos0 [7,3], axes [7,3], hand_rot [3,3],
#: hand_pos [3] (the fields of :class:`~coman_valve_ros.core.kinematics.ArmChain`)
CHAIN_SIZE = 7 * 9 + 7 * 3 + 7 * 3 + 9 + 3
#: doubles in the output of ``cvr_clik_step``: q_next [2,7], qdot [2,7], then p [3], R [3,3] per hand
CLIK_OUT_SIZE = 2 * 14 + 2 * 12


def pack_chains(chains) -> np.ndarray:
    """``[2, CHAIN_SIZE]`` input block of both arm chains (a mapping 'left'/'right' -> ArmChain)."""
    out = np.empty((2, CHAIN_SIZE))
    for i, arm in enumerate(('left', 'right')):
        c = chains[arm]
        out[i] = np.concatenate((np.ravel(c.rot0), np.ravel(c.pos0), np.ravel(c.axes), np.ravel(c.hand_rot),
                                 np.ravel(c.hand_pos)))
    return out


#: doubles per arm of ``cvr_planner_sense``'s F/T frame input: parent joint index, rotation [3,3], origin [3]
FT_SIZE = 1 + 9 + 3
#: doubles in ``cvr_planner_sense``'s output: p [2,3], R [2,3,3], hand wrench [2,6], hand-frame force [2,3],
#: then the largest effort ratio and its joint index
SENSE_OUT_SIZE = 6 + 18 + 12 + 6 + 2
#: longest running-median window of the compiled force filter [samples]
SENSE_MAX_WINDOW = 64


def pack_ft_frames(chains) -> np.ndarray | None:
    """``[2, FT_SIZE]`` F/T frame input of both arms (a mapping 'left'/'right' -> ArmChain), None when a chain
    has no F/T frame."""
    if any(chains[a].ft_joint is None for a in ('left', 'right')):
        return None
    return np.array([np.concatenate(((chains[a].ft_joint,), np.ravel(chains[a].ft_rot), chains[a].ft_pos))
                     for a in ('left', 'right')])


def realized_point_size(n_arms: int) -> int:
    """Doubles in the output of ``cvr_realized_point`` / ``_start``: K_c, dK [n,6,6], W [n,6,7], lin [n,7],
    f [n], c [n,7], k [n,7]."""
    return n_arms * (2 * 36 + 42 + 7 + 1 + 7 + 7)


class BlockPool:
    """Fresh ``[size]`` float arrays with their addresses known, for the kernels' outputs.

    Taking an array's address through ctypes costs about as much as a small numpy call, so arrays are cut
    from a pool of ``n`` rows whose base address is taken once; each :meth:`take` returns the next unused row
    and its address. A row is never handed out twice (a used-up pool is replaced, and lives on only as long as
    arrays cut from it do), so results that callers keep are never overwritten.
    """

    def __init__(self, size: int, n: int = 64) -> None:
        self.size, self.n = int(size), int(n)
        self._i = self.n
        self._pool = None
        self._base = 0

    def take(self) -> tuple:
        """``(array [size], address)`` of a new output block."""
        if self._i == self.n:
            self._pool = np.empty((self.n, self.size))
            self._base = self._pool.ctypes.data
            self._i = 0
        i = self._i
        self._i = i + 1
        return self._pool[i], self._base + 8 * self.size * i
