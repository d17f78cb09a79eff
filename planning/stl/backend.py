"""Array back-ends for the semantics: numpy 1-D arrays or CasADi column vectors.

Every semantics works on whole K-length column vectors (one per predicate term) so a CasADi
graph has a few vector operations per node instead of per-sample scalar loops.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from planning.stl.signals import Signals

Vector = Any  # np.ndarray (n,) or casadi SX/MX/DM (n x 1)


def is_symbolic(signals: Signals) -> bool:
    """True when any vehicle's positions are CasADi symbols (SX or MX)."""
    try:
        import casadi as ca
    except ImportError:  # pragma: no cover - casadi is a hard dependency
        return False
    return any(isinstance(p, ca.SX | ca.MX) for p in signals.values())


class NumpyOps:
    """numpy implementation of the vector operations."""

    symbolic = False

    def positions(self, signals: Signals) -> dict[str, np.ndarray]:
        out = {}
        for vid, p in signals.items():
            arr = np.asarray(p, dtype=float)
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise ValueError(f"signal {vid!r} must be K x 3 positions, got {arr.shape}")
            out[vid] = arr
        return out

    @staticmethod
    def column(p: np.ndarray, axis: int, lo: int, hi: int) -> np.ndarray:
        return p[lo : hi + 1, axis]

    exp = staticmethod(np.exp)
    log = staticmethod(np.log)
    sqrt = staticmethod(np.sqrt)
    tanh = staticmethod(np.tanh)
    fmin = staticmethod(np.minimum)
    fmax = staticmethod(np.maximum)

    @staticmethod
    def reduce_min(x: np.ndarray) -> float:
        return float(np.min(x))

    @staticmethod
    def reduce_max(x: np.ndarray) -> float:
        return float(np.max(x))

    @staticmethod
    def reduce_sum(x: np.ndarray) -> float:
        return float(np.sum(x))

    @staticmethod
    def concat(parts: Sequence[np.ndarray]) -> np.ndarray:
        return np.concatenate([np.reshape(p, -1) for p in parts])

    @staticmethod
    def zeros(n: int) -> np.ndarray:
        return np.zeros(n)

    @staticmethod
    def full(value: Any, n: int) -> np.ndarray:
        return np.full(n, float(value))

    @staticmethod
    def length(x: np.ndarray) -> int:
        return int(np.shape(x)[0])

    @staticmethod
    def at(x: np.ndarray, i: int) -> Any:
        return x[i]

    cumsum = staticmethod(np.cumsum)

    @staticmethod
    def constant(values: np.ndarray) -> np.ndarray:
        return np.asarray(values, dtype=float)


class CasadiOps:
    """CasADi implementation (SX or MX symbols; numeric signals become DM constants)."""

    symbolic = True

    def __init__(self) -> None:
        import casadi as ca

        self.ca = ca
        self.exp = ca.exp
        self.log = ca.log
        self.sqrt = ca.sqrt
        self.tanh = ca.tanh
        self.fmin = ca.fmin
        self.fmax = ca.fmax
        self.reduce_min = ca.mmin
        self.reduce_max = ca.mmax
        self.reduce_sum = ca.sum1
        self.cumsum = ca.cumsum

    def positions(self, signals: Signals) -> dict[str, Any]:
        ca = self.ca
        out = {}
        for vid, p in signals.items():
            if isinstance(p, ca.SX | ca.MX | ca.DM):
                if p.shape[1] != 3:
                    raise ValueError(f"signal {vid!r} must be K x 3 positions, got {p.shape}")
                out[vid] = p
            else:
                arr = np.asarray(p, dtype=float)
                if arr.ndim != 2 or arr.shape[1] != 3:
                    raise ValueError(f"signal {vid!r} must be K x 3 positions, got {arr.shape}")
                out[vid] = ca.DM(arr)
        return out

    @staticmethod
    def column(p: Any, axis: int, lo: int, hi: int) -> Any:
        return p[lo : hi + 1, axis]

    def concat(self, parts: Sequence[Any]) -> Any:
        return self.ca.vertcat(*parts)

    def zeros(self, n: int) -> Any:
        return self.ca.DM.zeros(n, 1)

    def full(self, value: Any, n: int) -> Any:
        return self.ca.repmat(value, n, 1)

    @staticmethod
    def length(x: Any) -> int:
        return int(x.shape[0])

    @staticmethod
    def at(x: Any, i: int) -> Any:
        return x[i]

    def constant(self, values: np.ndarray) -> Any:
        return self.ca.DM(np.asarray(values, dtype=float).reshape(-1, 1))


def ops_for(signals: Signals) -> NumpyOps | CasadiOps:
    """The back-end matching the signals: CasADi if any is symbolic, else numpy."""
    return CasadiOps() if is_symbolic(signals) else NumpyOps()
