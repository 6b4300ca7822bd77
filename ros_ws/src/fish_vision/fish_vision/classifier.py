"""Real-vs-virtual pixel classifier (paper section 5.1, step 2): an RBF SVM on scaled RGB, and the
exact 256^3 colour lookup table compiled from it for per-frame use.

No rclpy, no pickle. The SVM is stored as plain arrays (support vectors in scaled space, dual
coefficients, intercept, gamma, scaler mean/scale) and evaluated here with numpy, so a model file can be
rebuilt and checked without scikit-learn. scikit-learn is only needed to *train* (`train_svm`).

Decision convention (paper): f(p) > 0 -> real fish (label +1), otherwise virtual fish (label -1).
Features: z = (rgb / 255 - mean) / scale, channels in R, G, B order (frames arrive as BGR).

The lookup table holds one bit per 24-bit colour (2 MB packed, 16 MB as a bool array in memory) and is
*exact*: LUT[c] == (f(c) > 0) for every colour c, not a quantised approximation. Compiling it does not
evaluate the SVM on all 16.7 M colours: the colour cube is cut into 16^3-level cubes, f is evaluated at
each cube centre together with a bound on |grad f| inside the cube (from the RBF kernel's own gradient
bound per support vector); a cube whose |f(centre)| exceeds bound * half-diagonal cannot change sign and
is filled with one value; the others (those the decision surface may cross) are split in 8, recursively,
down to single colours.
"""

import hashlib

import numpy as np

from fish_core.atomic import atomic_write
from fish_core.npzfile import NpzError, read_npz

MODEL_KIND = 'fishrig-pixel-svm-v1'
LUT_KIND = 'fishrig-colour-lut-v1'
N_COLOURS = 1 << 24


class ModelError(ValueError):
    """A classifier model or LUT file that is missing, unreadable or inconsistent (message names the file)."""


def bgr_to_index(pixels_bgr):
    """(N, 3) uint8 BGR pixels -> (N,) int64 24-bit colour index (r << 16 | g << 8 | b)."""
    p = np.asarray(pixels_bgr)
    return (p[:, 2].astype(np.int64) << 16) | (p[:, 1].astype(np.int64) << 8) | p[:, 0].astype(np.int64)


def index_to_rgb(index):
    index = np.asarray(index, dtype=np.int64)
    return np.stack([(index >> 16) & 255, (index >> 8) & 255, index & 255], axis=1)


def _atomic_savez(path, **arrays):
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays))


def _load_npz(path, required):
    try:
        arrays = read_npz(path)          # headers checked first: no pickles, no oversized arrays
    except NpzError as err:
        raise ModelError(str(err)) from None
    missing = [k for k in required if k not in arrays]
    if missing:
        raise ModelError(f'{path} lacks arrays: {", ".join(missing)}')
    return arrays


class PixelSvm:
    """An RBF SVM decision function f(rgb) = sum_i alpha_i exp(-gamma |z - z_i|^2) + b on scaled RGB."""

    def __init__(self, support_vectors, dual_coef, intercept, gamma, mean, scale):
        self.support_vectors = np.ascontiguousarray(support_vectors, dtype=np.float64).reshape(-1, 3)
        self.dual_coef = np.ascontiguousarray(dual_coef, dtype=np.float64).reshape(-1)
        self.intercept = float(np.asarray(intercept, dtype=np.float64).reshape(-1)[0])
        self.gamma = float(np.asarray(gamma).reshape(-1)[0])
        self.mean = np.asarray(mean, dtype=np.float64).reshape(3)
        self.scale = np.asarray(scale, dtype=np.float64).reshape(3)
        if len(self.support_vectors) == 0 or len(self.support_vectors) != len(self.dual_coef):
            raise ModelError('SVM needs at least one support vector and one dual coefficient per vector')
        if not (self.gamma > 0 and np.all(self.scale > 0)):
            raise ModelError('SVM gamma and feature scales must be positive')
        for name in ('support_vectors', 'dual_coef', 'mean', 'scale'):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ModelError(f'SVM array {name} holds non-finite values')
        if not np.isfinite(self.intercept):
            raise ModelError('SVM intercept is not finite')
        self._sv_sq = np.einsum('ij,ij->i', self.support_vectors, self.support_vectors)

    # --- evaluation -----------------------------------------------------------------------------
    def scale_rgb(self, rgb):
        return (np.asarray(rgb, dtype=np.float64) / 255.0 - self.mean) / self.scale

    def _decision_scaled(self, z):
        d2 = np.einsum('ij,ij->i', z, z)[:, None] + self._sv_sq[None, :] - 2.0 * (z @ self.support_vectors.T)
        np.maximum(d2, 0.0, out=d2)
        np.multiply(d2, -self.gamma, out=d2)
        np.exp(d2, out=d2)
        return d2 @ self.dual_coef + self.intercept

    def decision_function(self, rgb, chunk=65536):
        """f for (N, 3) colours in R, G, B order (0..255); > 0 means real fish."""
        rgb = np.asarray(rgb).reshape(-1, 3)
        out = np.empty(len(rgb))
        for i in range(0, len(rgb), chunk):
            out[i:i + chunk] = self._decision_scaled(self.scale_rgb(rgb[i:i + chunk]))
        return out

    def is_real_bgr(self, pixels_bgr):
        """The per-pixel SVM decision on BGR pixels (the slow path the LUT replaces)."""
        p = np.asarray(pixels_bgr).reshape(-1, 3)
        return self.decision_function(p[:, ::-1]) > 0

    # --- storage --------------------------------------------------------------------------------
    def to_arrays(self):
        return dict(kind=np.array(MODEL_KIND), support_vectors=self.support_vectors,
                    dual_coef=self.dual_coef, intercept=np.array([self.intercept]),
                    gamma=np.array([self.gamma]), mean=self.mean, scale=self.scale,
                    feature_order=np.array('rgb/255 standardised'))

    def digest(self):
        h = hashlib.sha256()
        for k, v in self.to_arrays().items():
            if v.dtype.kind == 'f':
                h.update(k.encode())
                h.update(np.ascontiguousarray(v).tobytes())
        return h.hexdigest()[:16]

    def save(self, path, **extra):
        _atomic_savez(path, **self.to_arrays(), **extra)

    @classmethod
    def load(cls, path):
        arrays = _load_npz(path, ['kind', 'support_vectors', 'dual_coef', 'intercept', 'gamma', 'mean',
                                  'scale'])
        if str(arrays['kind']) != MODEL_KIND:
            raise ModelError(f'{path} is not a fishrig pixel SVM (kind={arrays["kind"]!s})')
        try:
            return cls(arrays['support_vectors'], arrays['dual_coef'], arrays['intercept'], arrays['gamma'],
                       arrays['mean'], arrays['scale'])
        except (ModelError, ValueError) as err:
            raise ModelError(f'{path}: {err}') from None

    @classmethod
    def from_sklearn(cls, svc, mean, scale):
        """From a fitted sklearn.svm.SVC(kernel='rbf') trained with labels -1 (virtual) / +1 (real)."""
        if list(svc.classes_) != [-1, 1]:
            raise ModelError(f'SVC must be trained on labels -1/+1, got {list(svc.classes_)}')
        return cls(svc.support_vectors_, svc.dual_coef_[0], svc.intercept_, svc._gamma, mean, scale)

    # --- LUT compilation ------------------------------------------------------------------------
    def _gradient_bound(self, centres_z, half_diag, chunk=4096):
        """Upper bound of |grad f| over each cell (ball of radius half_diag around each centre)."""
        g = self.gamma
        r_star = 1.0 / np.sqrt(2.0 * g)
        out = np.empty(len(centres_z))
        abs_a = np.abs(self.dual_coef)
        for i in range(0, len(centres_z), chunk):
            z = centres_z[i:i + chunk]
            d2 = (np.einsum('ij,ij->i', z, z)[:, None] + self._sv_sq[None, :]
                  - 2.0 * (z @ self.support_vectors.T))
            d = np.sqrt(np.maximum(d2, 0.0))
            lo = np.maximum(d - half_diag, 0.0)
            hi = d + half_diag
            # g(r) = 2 gamma r exp(-gamma r^2) rises up to r*, then falls: max over [lo, hi]
            r = np.where(hi <= r_star, hi, np.where(lo >= r_star, lo, r_star))
            out[i:i + chunk] = (2.0 * g * r * np.exp(-g * r * r)) @ abs_a
        return out

    def compile_lut(self, cell=16, leaf=1, progress=None):
        """The exact 2^24 bool table LUT[r << 16 | g << 8 | b] = f(r, g, b) > 0; returns (lut, stats).

        Octree refinement: start from cubes of `cell` colour levels; a cube whose centre value beats the
        gradient bound times its half-diagonal has one sign throughout and is filled at once; any other
        cube is split in 8 until it is `leaf` levels wide (1 = single colours), then every colour in it is
        evaluated.
        """
        if 256 % cell or cell % leaf or leaf < 1:
            raise ValueError('cell must divide 256 and leaf must divide cell')
        lut = np.zeros((256, 256, 256), dtype=bool)
        n = 256 // cell
        g = np.arange(n) * cell
        origins = np.stack(np.meshgrid(g, g, g, indexing='ij'), axis=-1).reshape(-1, 3)
        size = cell
        stats = dict(cells_filled=0, centres_evaluated=0, colours_evaluated=0)
        children = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing='ij'), axis=-1).reshape(-1, 3)
        while len(origins):
            if size <= leaf:
                offs = np.stack(np.meshgrid(*[np.arange(size)] * 3, indexing='ij'), axis=-1).reshape(-1, 3)
                batch = max(1, 65536 // len(offs))
                for i in range(0, len(origins), batch):
                    rgb = (origins[i:i + batch, None, :] + offs[None, :, :]).reshape(-1, 3)
                    lut[rgb[:, 0], rgb[:, 1], rgb[:, 2]] = self.decision_function(rgb) > 0
                stats['colours_evaluated'] += len(origins) * len(offs)
                break
            centres_z = self.scale_rgb(origins + (size - 1) / 2.0)
            half_diag = float(np.sqrt(np.sum((((size - 1) / 2.0) / 255.0 / self.scale) ** 2)))
            f_centre = np.concatenate([self._decision_scaled(centres_z[i:i + 65536])
                                       for i in range(0, len(centres_z), 65536)])
            bound = self._gradient_bound(centres_z, half_diag) * half_diag
            # generous margin for floating-point error in f itself
            certain = np.abs(f_centre) > bound * (1.0 + 1e-9) + 1e-9 * (1.0 + np.abs(f_centre))
            stats['centres_evaluated'] += len(origins)
            fill = origins[certain & (f_centre > 0)] // size
            if len(fill):
                grid = np.zeros((256 // size,) * 3, dtype=bool)
                grid[fill[:, 0], fill[:, 1], fill[:, 2]] = True
                lut |= grid.repeat(size, 0).repeat(size, 1).repeat(size, 2)
            stats['cells_filled'] += int(certain.sum())
            size //= 2
            origins = (origins[~certain][:, None, :] + children[None, :, :] * size).reshape(-1, 3)
            if progress is not None:
                progress(size, len(origins))
        stats['real_fraction'] = float(lut.mean())
        return lut.reshape(-1), stats


class ColourLut:
    """Per-frame classifier: one bool per 24-bit colour (True = real fish)."""

    def __init__(self, table, source='', model_digest=''):
        table = np.asarray(table, dtype=bool).reshape(-1)
        if table.size != N_COLOURS:
            raise ModelError(f'colour LUT must hold {N_COLOURS} entries, got {table.size}')
        self.table = table
        self.source = source
        self.model_digest = model_digest

    @classmethod
    def all_real(cls):
        """No classifier (nothing displayed): every foreground pixel counts as a real fish."""
        return cls(np.ones(N_COLOURS, dtype=bool), source='all-real')

    def is_real_bgr(self, pixels_bgr):
        return self.table[bgr_to_index(pixels_bgr)]

    def save(self, path):
        _atomic_savez(path, kind=np.array(LUT_KIND), bits=np.packbits(self.table),
                      order=np.array('r<<16|g<<8|b'), model_digest=np.array(self.model_digest))

    @classmethod
    def load(cls, path):
        arrays = _load_npz(path, ['kind', 'bits'])
        if str(arrays['kind']) != LUT_KIND:
            raise ModelError(f'{path} is not a fishrig colour LUT (kind={arrays["kind"]!s})')
        bits = arrays['bits']
        if bits.dtype != np.uint8 or bits.size != N_COLOURS // 8:
            raise ModelError(f'{path}: LUT bits must be {N_COLOURS // 8} bytes of uint8, '
                             f'got {bits.size} {bits.dtype}')
        digest = str(arrays['model_digest']) if 'model_digest' in arrays else ''
        return cls(np.unpackbits(bits).astype(bool), source=str(path), model_digest=digest)


def train_svm(real_bgr, virtual_bgr, C=1.0, gamma='scale', max_per_class=3000, test_fraction=0.25, seed=0):
    """Fit the RBF SVM on labelled pixels; returns (PixelSvm, report dict with held-out accuracy)."""
    from sklearn.svm import SVC

    rng = np.random.default_rng(seed)
    real = np.asarray(real_bgr, dtype=np.uint8).reshape(-1, 3)
    virt = np.asarray(virtual_bgr, dtype=np.uint8).reshape(-1, 3)
    if len(real) < 4 or len(virt) < 4:
        raise ModelError(f'need at least 4 pixels of each class (got {len(real)} real, {len(virt)} virtual)')

    def split(p):
        p = p[rng.permutation(len(p))][:int(max_per_class / (1 - test_fraction))]
        k = max(1, int(round(len(p) * test_fraction)))
        return p[k:], p[:k]

    real_tr, real_te = split(real)
    virt_tr, virt_te = split(virt)
    X_tr = np.concatenate([real_tr, virt_tr])[:, ::-1] / 255.0     # RGB order
    y_tr = np.concatenate([np.ones(len(real_tr), int), -np.ones(len(virt_tr), int)])
    mean = X_tr.mean(axis=0)
    scale = X_tr.std(axis=0)
    scale[scale < 1e-3] = 1e-3
    svc = SVC(kernel='rbf', C=C, gamma=gamma)
    svc.fit((X_tr - mean) / scale, y_tr)
    model = PixelSvm.from_sklearn(svc, mean, scale)
    te = np.concatenate([real_te, virt_te])
    y_te = np.concatenate([np.ones(len(real_te), bool), np.zeros(len(virt_te), bool)])
    pred = model.is_real_bgr(te)
    sk = svc.decision_function((te[:, ::-1] / 255.0 - mean) / scale)
    report = dict(train_real=len(real_tr), train_virtual=len(virt_tr), test_real=len(real_te),
                  test_virtual=len(virt_te), support_vectors=len(model.support_vectors),
                  accuracy=float(np.mean(pred == y_te)),
                  accuracy_real=float(np.mean(pred[y_te])), accuracy_virtual=float(np.mean(~pred[~y_te])),
                  max_abs_diff_vs_sklearn=float(np.max(np.abs(sk - model.decision_function(te[:, ::-1])))),
                  gamma=model.gamma, C=float(C))
    return model, report
