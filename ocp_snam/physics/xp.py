"""A small array-namespace shim so that each energy term is written once.

The same expression runs on numpy arrays (simulation), CasADi SX (OCPs) and torch tensors (learning).
Conventions: a vector is 1-D for numpy/torch and an (n, 1) column for CasADi; a "matrix" is (rows, cols)
everywhere. Constants (geometry, obstacle data) may be numpy arrays; :meth:`const` converts them.
Only the operations the energies need are here, on purpose.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class NumpyOps:
    """Backend for numpy float64 arrays."""

    name = "numpy"

    @staticmethod
    def const(a):
        return np.asarray(a, dtype=float)

    sqrt = staticmethod(np.sqrt)
    log = staticmethod(np.log)
    tanh = staticmethod(np.tanh)
    exp = staticmethod(np.exp)

    @staticmethod
    def where(cond, a, b):
        return np.where(cond, a, b)

    @staticmethod
    def minimum(a, b):
        return np.minimum(a, b)

    @staticmethod
    def maximum(a, b):
        return np.maximum(a, b)

    @staticmethod
    def clip(a, lo, hi):
        return np.clip(a, lo, hi)

    @staticmethod
    def outer_sub(col, row):
        """(K,) and (C,) -> (K, C) matrix ``col[j] - row[i]``."""
        return col[:, None] - row[None, :]

    @staticmethod
    def wsum_rows(w, m):
        """Weighted sum over rows: (K,) constant weights, (K, C) -> (C,)."""
        return w @ m

    @staticmethod
    def sub_row(m, row):
        """(K, C) minus a (C,) row broadcast over rows."""
        return m - row[None, :]

    @staticmethod
    def quad(y, S):
        """``y^T S y`` for a (n,) vector and a constant (n, n) matrix."""
        return y @ (np.asarray(S, float) @ y)

    @staticmethod
    def dot(a, b):
        return a @ b

    @staticmethod
    def sum(a):
        return np.sum(a)

    @staticmethod
    def amin(a):
        return np.min(a)

    @staticmethod
    def vec(*items):
        return np.array(items, dtype=float)

    @staticmethod
    def row_slice(a, i):
        return a[i]


class TorchOps:
    """Backend for torch tensors (float64 when compared with CasADi)."""

    name = "torch"

    def __init__(self, dtype=None):
        import torch

        self.torch = torch
        self.dtype = dtype or torch.float64

    def const(self, a):
        if isinstance(a, self.torch.Tensor):
            return a
        return self.torch.as_tensor(np.asarray(a, dtype=float), dtype=self.dtype)

    def sqrt(self, a):
        return self.torch.sqrt(a)

    def log(self, a):
        return self.torch.log(a)

    def tanh(self, a):
        return self.torch.tanh(a)

    def exp(self, a):
        return self.torch.exp(a)

    def where(self, cond, a, b):
        t = self.torch
        a = a if isinstance(a, t.Tensor) else t.as_tensor(a, dtype=self.dtype)
        b = b if isinstance(b, t.Tensor) else t.as_tensor(b, dtype=self.dtype)
        return t.where(cond, a, b)

    def minimum(self, a, b):
        return self.torch.minimum(self.const(a), self.const(b))

    def maximum(self, a, b):
        return self.torch.maximum(self.const(a), self.const(b))

    def clip(self, a, lo, hi):
        return self.torch.clamp(a, lo, hi)

    def outer_sub(self, col, row):
        return col[:, None] - row[None, :]

    def wsum_rows(self, w, m):
        return self.const(w) @ m

    def sub_row(self, m, row):
        return m - self.const(row)[None, :]

    def quad(self, y, S):
        return y @ (self.const(S) @ y)

    def dot(self, a, b):
        return a @ b

    def sum(self, a):
        return self.torch.sum(a)

    def amin(self, a):
        return self.torch.min(a)

    def vec(self, *items):
        return self.torch.stack([i if isinstance(i, self.torch.Tensor) else self.const(i) for i in items])

    def row_slice(self, a, i):
        return a[i]


class CasadiOps:
    """Backend for CasADi SX/MX expressions; vectors are columns."""

    name = "casadi"

    def __init__(self):
        import casadi

        self.ca = casadi

    def const(self, a):
        if isinstance(a, (self.ca.SX, self.ca.MX, self.ca.DM)):
            return a
        a = np.asarray(a, dtype=float)
        return self.ca.DM(a.reshape(-1, 1) if a.ndim == 1 else a)

    def sqrt(self, a):
        return self.ca.sqrt(a)

    def log(self, a):
        return self.ca.log(a)

    def tanh(self, a):
        return self.ca.tanh(a)

    def exp(self, a):
        return self.ca.exp(a)

    def where(self, cond, a, b):
        return self.ca.if_else(cond, a, b)

    def minimum(self, a, b):
        return self.ca.fmin(a, b)

    def maximum(self, a, b):
        return self.ca.fmax(a, b)

    def clip(self, a, lo, hi):
        return self.ca.fmin(self.ca.fmax(a, lo), hi)

    def outer_sub(self, col, row):
        col, row = self.const(col), self.const(row)
        return self.ca.repmat(col, 1, row.shape[0]) - self.ca.repmat(row.T, col.shape[0], 1)

    def wsum_rows(self, w, m):
        return self.ca.mtimes(m.T, self.const(w))

    def sub_row(self, m, row):
        return m - self.ca.repmat(self.const(row).T, m.shape[0], 1)

    def quad(self, y, S):
        return self.ca.mtimes(y.T, self.ca.mtimes(self.const(S), y))

    def dot(self, a, b):
        return self.ca.dot(self.const(a), self.const(b))

    def sum(self, a):
        return self.ca.sum1(self.ca.sum2(a))

    def amin(self, a):
        return self.ca.mmin(a)

    def vec(self, *items):
        return self.ca.vertcat(*items)

    def row_slice(self, a, i):
        return a[i]


def backend_of(x: Any):
    """The shim for the type of ``x`` (numpy array, torch tensor or CasADi expression)."""
    mod = type(x).__module__
    if mod.startswith("torch"):
        return TorchOps(x.dtype)
    if mod.startswith("casadi"):
        return CasadiOps()
    return NumpyOps()
