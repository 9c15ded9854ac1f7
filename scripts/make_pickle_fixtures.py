"""Write tiny SMPL-format models in every pickle flavour the .pkl loader must read.

Run once (with numpy and scipy): python scripts/make_pickle_fixtures.py
Writes crates/smpl/tests/data/pickle/: tiny.npz (the reference, np.savez) and the same model
as pickles of protocols 0-5, a Python-2-style protocol-2 pickle (byte strings as BINSTRING,
numpy.core / scipy.sparse.csc / copy_reg names, like the official SMPL files), a variant with a
csr J_regressor, big-endian and Fortran-ordered arrays and odd index dtypes, and a file whose
shapedirs is wrapped in a (stand-in) chumpy.ch.Ch object; and tiny_sparse_jreg.npz, an npz
whose J_regressor is a scipy csc matrix stored as a pickled object array (what np.savez makes of
the .pkl dict).
"""
import io
import os
import pickle
import struct
import sys
import types

import numpy as np
import scipy.sparse as sp

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'crates', 'smpl', 'tests', 'data', 'pickle')
PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]


def f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def tiny():
    rng = np.random.default_rng(7)
    V, NB = 4, 3
    jr = np.zeros((24, V))
    for j in range(24):
        a, b = rng.choice(V, 2, replace=False)
        jr[j, a] = 0.75
        jr[j, b] = 0.25
    w = rng.uniform(0, 1, (V, 24))
    w = f32(w / w.sum(1, keepdims=True))
    kt = np.stack([np.array(PARENTS), np.arange(24)]).astype(np.int64)
    kt[0, 0] = 4294967295
    return dict(
        v_template=f32(rng.normal(0, 0.3, (V, 3))),
        shapedirs=f32(rng.normal(0, 0.01, (V, 3, NB))),
        posedirs=f32(rng.normal(0, 0.01, (V, 3, 207))),
        J_regressor=jr,
        weights=w,
        kintree_table=kt,
        f=np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]], dtype=np.uint32),
    )


def with_sparse(m, fmt='csc'):
    d = dict(m)
    d['J_regressor'] = sp.csc_matrix(m['J_regressor']) if fmt == 'csc' else sp.csr_matrix(m['J_regressor'])
    d['bs_style'] = 'lbs'
    d['bs_type'] = 'lrotmin'
    return d


class Py2Pickler(pickle._Pickler):
    """Protocol 2 as Python 2 wrote it: byte strings and str as BINSTRING."""
    dispatch = pickle._Pickler.dispatch.copy()

    def save_py2_str(self, obj):
        b = obj if isinstance(obj, bytes) else obj.encode('latin1')
        if len(b) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(b)]) + b)
        else:
            self.write(pickle.BINSTRING + struct.pack('<i', len(b)) + b)
        self.memoize(obj)

    dispatch[bytes] = save_py2_str
    dispatch[str] = save_py2_str


def py2_pickle(obj):
    buf = io.BytesIO()
    Py2Pickler(buf, protocol=2).dump(obj)
    data = buf.getvalue()
    # GLOBAL names are newline-terminated text without a length: rename them as Python 2 had them.
    for new, old in [(b'numpy._core.multiarray\n', b'numpy.core.multiarray\n'),
                     (b'scipy.sparse._csc\n', b'scipy.sparse.csc\n'),
                     (b'copyreg\n', b'copy_reg\n')]:
        data = data.replace(b'c' + new, b'c' + old)
    return data


def chumpy_like(m):
    """shapedirs wrapped like chumpy.ch.Ch (NEWOBJ of chumpy.ch.Ch + a state dict)."""
    mod = types.ModuleType('chumpy.ch')

    class Ch(object):
        pass
    Ch.__module__ = 'chumpy.ch'
    Ch.__qualname__ = 'Ch'
    mod.Ch = Ch
    sys.modules['chumpy'] = types.ModuleType('chumpy')
    sys.modules['chumpy.ch'] = mod
    c = Ch()
    c.__dict__.update({'x': m['shapedirs'], '_dirty_vars': set()})
    d = with_sparse(m)
    d['shapedirs'] = c
    return pickle.dumps(d, protocol=2)


def main():
    os.makedirs(OUT, exist_ok=True)
    m = tiny()
    np.savez(os.path.join(OUT, 'tiny.npz'), **m)
    for proto in range(6):
        with open(os.path.join(OUT, f'tiny_p{proto}.pkl'), 'wb') as fh:
            pickle.dump(with_sparse(m), fh, protocol=proto)
    with open(os.path.join(OUT, 'tiny_py2.pkl'), 'wb') as fh:
        fh.write(py2_pickle(with_sparse(m)))
    odd = with_sparse(m, 'csr')
    odd['posedirs'] = m['posedirs'].astype('>f8')
    odd['weights'] = np.asfortranarray(m['weights'].astype(np.float32))
    odd['f'] = m['f'].astype(np.int16)
    odd['kintree_table'] = m['kintree_table'].astype(np.float32)
    odd['v_template'] = np.asfortranarray(m['v_template'])
    with open(os.path.join(OUT, 'tiny_odd.pkl'), 'wb') as fh:
        pickle.dump(odd, fh, protocol=2)
    with open(os.path.join(OUT, 'tiny_chumpy.pkl'), 'wb') as fh:
        fh.write(chumpy_like(m))
    # np.savez of the .pkl-style dict: J_regressor becomes a pickled object array.
    np.savez(os.path.join(OUT, 'tiny_sparse_jreg.npz'), **with_sparse(m))
    for name in sorted(os.listdir(OUT)):
        print(name, os.path.getsize(os.path.join(OUT, name)))


if __name__ == '__main__':
    main()
