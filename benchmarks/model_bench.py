"""Error against run time for the optics model: one run prints every row.

    python benchmarks/model_bench.py            # full run (N = 4 M timing, 10 M memory)
    python benchmarks/model_bench.py --quick    # small N, for the smoke test
    python benchmarks/model_bench.py --numpy    # every model call on the numpy path

"path:" names the model's path timed (numba kernels, or numpy); "numpy path" rows time numpy.

Inverse: closed form, double-angle approximation, first-order linearisation, bilinear lookup
tables (3 sizes), Newton from the double-angle guess (1, 2, 3 iterations): max and RMS
pointing error (µrad) over the 23° (E/W) x 21° (N/S) field, and ns per point. Forward: the
model against the paper's corrected closed form, a per-point 3x3 matrix product (vectorised)
and a plain Python loop. Targets are printed with PASS/FAIL; nothing here is asserted by a test.
Pinned to one core and one BLAS/OpenMP thread; times are the best of several repeats.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported: one thread everywhere

import argparse  # noqa: E402
import gc  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from bench.model import paper  # noqa: E402
from bench.model import Mirror, earth_point, los_from_scan_angles, pointing_error  # noqa: E402
from bench.model import _accel  # noqa: E402

FIELD_EW = math.radians(23.0) / 2
FIELD_NS = math.radians(21.0) / 2
MODES = ("planar", "y45", "x45")
M_PAPER = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
UR = 1e6  # rad -> µrad

# targets (name, limit, unit); the forward figures are for the planar mirror
FWD_MIN_RATE = 20e6
FWD_MAX_VS_SINCOS = 3.0
INV_MAX_VS_FWD = 2.0
MEM_MAX_VS_OUTPUT = 1.1  # tracemalloc peak during the call / bytes returned

# The single-pass libm floor: one C loop calling sincos() for β and α per point and writing a
# 3-vector, built at benchmark time with the system compiler into a temporary directory and
# loaded with ctypes (nothing is committed or installed). numpy's sin+cos is four passes over
# memory (sin β, cos β, sin α, cos α), each through numpy's own SIMD kernels.
_FLOOR_C = r"""
#define _GNU_SOURCE
#include <math.h>
void floor_sincos(const double *b, const double *a, double *out, long n) {
    for (long i = 0; i < n; i++) {
        double sb, cb, sa, ca;
        sincos(b[i], &sb, &cb);
        sincos(a[i], &sa, &ca);
        out[3 * i] = sb * ca;
        out[3 * i + 1] = cb * sa;
        out[3 * i + 2] = cb * ca;
    }
}
"""


def build_floor():
    """(callable(beta, alpha, out), description) of the single-pass C loop, or (None, reason)."""
    import ctypes
    import shutil
    import subprocess
    import tempfile
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return None, "not measured: no C compiler on PATH (set CC)"
    tmp = tempfile.mkdtemp(prefix="model_bench_floor_")
    src, lib = os.path.join(tmp, "floor.c"), os.path.join(tmp, "floor.so")
    with open(src, "w") as fh:
        fh.write(_FLOOR_C)
    flags = ["-O2", "-fPIC", "-shared", "-fno-math-errno"]
    try:
        subprocess.run([cc, *flags, src, "-o", lib, "-lm"], check=True, capture_output=True, text=True)
        version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
        dll = ctypes.CDLL(lib)
    except (OSError, subprocess.CalledProcessError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        return None, f"not measured: {cc} failed ({str(exc).splitlines()[0]})"
    shutil.rmtree(tmp, ignore_errors=True)  # the loaded library stays mapped
    fn = dll.floor_sincos
    ptr = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [ptr, ptr, ptr, ctypes.c_long]
    fn.restype = None

    def call(b, a, out):
        fn(b.ctypes.data_as(ptr), a.ctypes.data_as(ptr), out.ctypes.data_as(ptr), b.size)
    return call, f"C loop, glibc sincos, built now with {version} {' '.join(flags)}"


def pin_one_core() -> str:
    """Pin this process to one CPU (the last it may use); return a description."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return f"pinned to CPU {cpus[-1]} of {len(cpus)} allowed"
    except (AttributeError, OSError) as exc:  # not Linux, or not permitted
        return f"not pinned ({exc.__class__.__name__})"


def machine(pinned: str) -> list[str]:
    """CPU model, cores, pinning, load, numpy and BLAS: the context of every figure below."""
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        blas_s = f"{blas.get('name')} {blas.get('version', '')}".strip()
    except Exception:  # older numpy: no dict mode
        blas_s = "unknown"
    threads = ", ".join(f"{v}={os.environ.get(v)}" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"))
    return [
        f"machine: {cpu}; {os.cpu_count()} logical cores; {pinned}; load average "
        f"{os.getloadavg()[0]:.2f} at start (the machine may be shared: times are best of the repeats, "
        f"interleaved)",
        f"python {platform.python_version()}, numpy {np.__version__}, BLAS {blas_s} ({threads})",
    ]


def best_time(fn, repeats: int) -> float:
    """Best wall time (s) of ``repeats`` calls of fn(), after one warm-up call."""
    fn()
    best = math.inf
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def best_times(fns: dict, repeats: int) -> dict:
    """Best wall time (s) of each fn, the calls interleaved round-robin so that a load change on a
    shared machine hits all of them alike (their ratios are what the targets compare)."""
    for fn in fns.values():
        fn()  # warm-up
    best = {k: math.inf for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            gc.collect()
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


# ------------------------------------------------------------------------------------------
# forward variants
# ------------------------------------------------------------------------------------------

def rot_axis_batch(q, beta):
    """Rotation matrices about unit q by beta (N,), shape (N, 3, 3): cos I + sin K + (1-cos) q qᵀ."""
    q = np.asarray(q, float)
    K = np.array([[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]])
    c = np.cos(beta)[:, None, None]
    s = np.sin(beta)[:, None, None]
    return c * np.eye(3) + s * K + (1 - c) * np.outer(q, q)


def rot_z_batch(alpha):
    c, s = np.cos(alpha), np.sin(alpha)
    R = np.zeros(alpha.shape + (3, 3))
    R[:, 0, 0] = c
    R[:, 0, 1] = -s
    R[:, 1, 0] = s
    R[:, 1, 1] = c
    R[:, 2, 2] = 1.0
    return R


def los_matrix_product(q, beta, alpha):
    """Per-point P = C M Cᵀ with C = R_Q(β) R_z(α), vectorised 3x3 products; s = P e_x, (N, 3)."""
    C = np.matmul(rot_axis_batch(q, beta), rot_z_batch(alpha))
    P = np.matmul(np.matmul(C, M_PAPER), np.swapaxes(C, -1, -2))  # the whole P, as eq. (2) reads
    return np.ascontiguousarray(P[:, :, 0])


def los_paper(mode, beta, alpha):
    """The paper's corrected closed forms (bench.model.paper), naive numpy: (N, 3)."""
    sx, sy, sz, _, _ = paper.closed_form_vectors(mode, beta, alpha)
    return np.stack([sx, sy, sz], axis=-1)


def los_python_loop(q, beta, alpha):
    """Plain Python per point: Rodrigues C_Q, C_z, then s = C M Cᵀ e_x (P's first column only)."""
    qx, qy, qz = (float(v) for v in q)
    out = []
    for b, a in zip(beta.tolist(), alpha.tolist()):
        cb, sb = math.cos(b), math.sin(b)
        h = 1.0 - cb
        RQ = [[cb + qx * qx * h, qx * qy * h - qz * sb, qx * qz * h + qy * sb],
              [qy * qx * h + qz * sb, cb + qy * qy * h, qy * qz * h - qx * sb],
              [qz * qx * h - qy * sb, qz * qy * h + qx * sb, cb + qz * qz * h]]
        ca, sa = math.cos(a), math.sin(a)
        Rz = [[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]]
        C = [[sum(RQ[i][k] * Rz[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        CM = [[sum(C[i][k] * M_PAPER[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        out.append([sum(CM[i][k] * C[0][k] for k in range(3)) for i in range(3)])
    return np.array(out)


# ------------------------------------------------------------------------------------------
# inverse variants
# ------------------------------------------------------------------------------------------

def ns_sign(mirror) -> float:
    """Sign of d(ns)/d(beta) at rest: + for planar and y45, - for x45."""
    h = 1e-6
    return float(np.sign(mirror.forward(h, 0.0).ns - mirror.forward(-h, 0.0).ns))


def inv_double_angle(mirror, ew, ns, sgn):
    """mechanical = optical / 2 (the approximation the paper warns against), sign-aware in N/S."""
    return sgn * ns / 2, ew / 2


def jacobian_at(mirror, beta, alpha, h=1e-7):
    """d(ew, ns)/d(beta, alpha), per point by forward differences: 4 arrays."""
    f0 = mirror.forward(beta, alpha)
    e0, n0 = f0.ew, f0.ns
    fb = mirror.forward(beta + h, alpha)
    fa = mirror.forward(beta, alpha + h)
    return (fb.ew - e0) / h, (fa.ew - e0) / h, (fb.ns - n0) / h, (fa.ns - n0) / h, e0, n0


def linearisation(mirror):
    """First-order inverse about the rest pose: J(0)^-1 (ew, ns), as a 2x2 matrix."""
    j = [float(np.asarray(x).ravel()[0]) for x in jacobian_at(mirror, np.zeros(1), np.zeros(1), h=1e-6)[:4]]
    J = np.array([[j[0], j[1]], [j[2], j[3]]])  # rows ew, ns; columns beta, alpha
    return np.linalg.inv(J)


def inv_linear(Jinv, ew, ns):
    return Jinv[0, 0] * ew + Jinv[0, 1] * ns, Jinv[1, 0] * ew + Jinv[1, 1] * ns


def build_lut(mirror, n):
    """Inverse sampled on an n x n grid of targets over the field: (grid_ew, grid_ns, B, A)."""
    ge = np.linspace(-FIELD_EW, FIELD_EW, n)
    gn = np.linspace(-FIELD_NS, FIELD_NS, n)
    B, A = mirror.inverse(ge[:, None], gn[None, :])
    return ge, gn, np.asarray(B), np.asarray(A)


def inv_lut(lut, ew, ns):
    """Bilinear interpolation of a lookup table (targets inside the field)."""
    ge, gn, B, A = lut
    n = ge.size
    fe = (ew - ge[0]) / (ge[1] - ge[0])
    fn = (ns - gn[0]) / (gn[1] - gn[0])
    i = np.clip(fe.astype(np.intp), 0, n - 2)
    j = np.clip(fn.astype(np.intp), 0, n - 2)
    te = fe - i
    tn = fn - j
    w00 = (1 - te) * (1 - tn)
    w10 = te * (1 - tn)
    w01 = (1 - te) * tn
    w11 = te * tn
    out = []
    for T in (B, A):
        out.append(T[i, j] * w00 + T[i + 1, j] * w10 + T[i, j + 1] * w01 + T[i + 1, j + 1] * w11)
    return out[0], out[1]


def inv_newton(mirror, ew, ns, sgn, iterations):
    """Newton on forward(beta, alpha) = (ew, ns) from the double-angle guess."""
    b, a = inv_double_angle(mirror, ew, ns, sgn)
    for _ in range(iterations):
        jbe, jae, jbn, jan, e0, n0 = jacobian_at(mirror, b, a)
        re, rn = ew - e0, ns - n0
        det = jbe * jan - jae * jbn
        b = b + (jan * re - jae * rn) / det
        a = a + (jbe * rn - jbn * re) / det
    return b, a


# ------------------------------------------------------------------------------------------

def field_targets(n, rng):
    """n random targets uniform over the field, plus its corners and edge midpoints (rad)."""
    ew = rng.uniform(-FIELD_EW, FIELD_EW, n)
    ns = rng.uniform(-FIELD_NS, FIELD_NS, n)
    e = [FIELD_EW, -FIELD_EW, 0.0]
    s = [FIELD_NS, -FIELD_NS, 0.0]
    extra = np.array([(x, y) for x in e for y in s])
    return np.concatenate([ew, extra[:, 0]]), np.concatenate([ns, extra[:, 1]])


def errors_urad(mirror, b, a, target_los):
    tot = pointing_error(mirror.forward(b, a).los, target_los).total
    tot = np.asarray(tot)
    return float(np.max(tot)) * UR, float(np.sqrt(np.mean(tot * tot))) * UR


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small N and few repeats (smoke test)")
    ap.add_argument("--n", type=int, default=None, help="points for the timings (default 4e6; quick 2e4)")
    ap.add_argument("--mem-n", type=int, default=None, help="points for the memory checks (default 1e7; quick 5e5)")
    ap.add_argument("--repeats", type=int, default=None, help="best of this many (default 5; quick 2)")
    ap.add_argument("--numpy", action="store_true", help="run the model on its numpy path only (no numba)")
    args = ap.parse_args(argv)
    return _accel.numpy_only()(_run)(args) if args.numpy else _run(args)


def _run(args) -> int:
    n = args.n or (20_000 if args.quick else 4_000_000)
    mem_n = args.mem_n or (500_000 if args.quick else 10_000_000)
    reps = args.repeats or (2 if args.quick else 5)
    n_err = 20_000 if args.quick else 400_000
    n_loop = 2_000 if args.quick else 20_000

    pinned = pin_one_core()
    lines = machine(pinned)
    rng = np.random.default_rng(1)
    planar = Mirror.planar()
    q_planar = planar.outer_axis
    path = _accel.status()
    short = "numba kernel" if path.startswith("numba kernel") else "numpy"
    k, first = _accel.MIN_POINTS, []
    for call in (lambda z: planar.forward(z, z).los, lambda z: planar.inverse(z, z)):
        t0 = time.perf_counter()
        first.append((call(np.zeros(k)), time.perf_counter() - t0)[1])
    lines.append(f"path: {path}, for float64 arrays of >= {k} points; first call of forward "
                 f"{first[0]:.2f} s, of inverse {first[1]:.2f} s (numba's import and JIT, or its cache in "
                 f"bench/model/__pycache__)")

    # ---- forward ---------------------------------------------------------------------
    beta = rng.uniform(-FIELD_NS, FIELD_NS, n)
    alpha = rng.uniform(-FIELD_EW / 2, FIELD_EW / 2, n)
    ref_los = planar.forward(beta, alpha).los
    buf = [np.empty(n) for _ in range(4)]

    def sincos_alloc():
        return np.sin(beta), np.cos(beta), np.sin(alpha), np.cos(alpha)

    def sincos_out():
        np.sin(beta, out=buf[0]); np.cos(beta, out=buf[1])  # noqa: E702
        np.sin(alpha, out=buf[2]); np.cos(alpha, out=buf[3])  # noqa: E702

    tew = rng.uniform(-FIELD_EW, FIELD_EW, n)
    tns = rng.uniform(-FIELD_NS, FIELD_NS, n)
    floor_fn, floor_what = build_floor()
    numpy_path = lambda fn: _accel.numpy_only()(fn)  # noqa: E731 (a fresh numpy_only() per call)
    fns = {"sc": sincos_alloc, "sc_out": sincos_out, "fwd": lambda: planar.forward(beta, alpha).los,
           "inv": lambda: planar.inverse(tew, tns), "paper": lambda: los_paper("planar", beta, alpha),
           "fwd_np": numpy_path(lambda: planar.forward(beta, alpha).los),
           "inv_np": numpy_path(lambda: planar.inverse(tew, tns))}
    if floor_fn is not None:
        floor_out = np.empty((n, 3))
        fns["floor"] = lambda: floor_fn(beta, alpha, floor_out)
    t = best_times(fns, reps)
    t_floor = t.get("floor")
    t_sc, t_sc_out, t_fwd, t_inv, t_paper = t["sc"], t["sc_out"], t["fwd"], t["inv"], t["paper"]
    t_fwd_np, t_inv_np = t["fwd_np"], t["inv_np"]
    n_mat = min(n, 1_000_000)  # the (N, 3, 3) temporaries are large; per-point cost is flat
    t_mat = best_time(lambda: los_matrix_product(q_planar, beta[:n_mat], alpha[:n_mat]), reps) * n / n_mat
    t_loop = best_time(lambda: los_python_loop(q_planar, beta[:n_loop], alpha[:n_loop]), 1) * n / n_loop
    d_paper = float(np.max(np.abs(los_paper("planar", beta, alpha) - ref_los)))
    d_mat = float(np.max(np.abs(los_matrix_product(q_planar, beta[:n_mat], alpha[:n_mat]) - ref_los[:n_mat])))
    d_loop = float(np.max(np.abs(los_python_loop(q_planar, beta[:n_loop], alpha[:n_loop]) - ref_los[:n_loop])))
    del ref_los

    lines.append("")
    lines.append(f"Forward, planar mirror, float64, N = {n:,} (β ±10.5°, α ±5.75°), best of {reps}")
    lines.append(f"  {'method':<46}{'ns/pt':>9}{'M LOS/s':>10}{'x sin+cos':>11}{'max |Δlos|':>12}")

    def frow(name, t, dev):
        dv = "reference" if dev is None else f"{dev:.1e}"
        return f"  {name:<46}{t / n * 1e9:9.2f}{n / t / 1e6:10.1f}{t / t_sc:11.2f}{dv:>12}"

    lines.append(frow("numpy sin+cos of beta and alpha (allocating)", t_sc, None).replace("reference", "-"))
    lines.append(frow("numpy sin+cos of beta and alpha (out=)", t_sc_out, None).replace("reference", "-"))
    if t_floor is not None:
        lines.append(frow("libm sincos, single pass (compiled C loop)", t_floor, None).replace("reference", "-"))
    else:
        lines.append(f"  {'libm sincos, single pass (compiled C loop)':<46}{'-':>9}  ({floor_what})")
    lines.append(frow(f"model: Mirror.forward(beta, alpha).los [{short}]", t_fwd, None))
    lines.append(frow("model, numpy path (numba off)", t_fwd_np, None).replace("reference", "-"))
    lines.append(frow("paper closed form, corrected (naive numpy)", t_paper, d_paper))
    lines.append(frow(f"per-point P = C M Cᵀ, 3x3 matmul ({n_mat:,} pts)", t_mat, d_mat))
    lines.append(frow(f"plain Python loop ({n_loop:,} points, scaled)", t_loop, d_loop))
    lines.append("  floors: numpy sin+cos = four passes (sin β, cos β, sin α, cos α), what the target compares")
    lines.append(f"  with; the single-pass libm floor is the real limit of this arithmetic: {floor_what}")

    # ---- memory (10 M points) ------------------------------------------------------------
    mb = rng.uniform(-FIELD_NS, FIELD_NS, mem_n)
    ma = rng.uniform(-FIELD_EW / 2, FIELD_EW / 2, mem_n)

    def peak_of(fn, *args):
        """(tracemalloc peak during fn(*args), bytes of the arrays it returns)."""
        gc.collect()
        tracemalloc.start()
        r = fn(*args)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        r = (r.total, r.ew, r.ns) if hasattr(r, "total") else r
        return peak, sum(np.asarray(x).nbytes for x in r)

    peak_f, out_f = peak_of(lambda b, a: [planar.forward(b, a).los], mb, ma)
    peak_i, out_i = peak_of(planar.inverse, mb, ma)
    los_a = planar.forward(mb, ma).los
    los_b = planar.forward(mb + 1e-6, ma).los
    del mb, ma
    peak_p, out_p = peak_of(pointing_error, los_a, los_b)
    del los_b
    peak_e, out_e = peak_of(earth_point, los_a, 0.0)
    del los_a

    lines.append("")
    lines.append("Targets")
    rate = n / t_fwd
    lines.append(f"  forward >= {FWD_MIN_RATE / 1e6:.0f} M LOS/s on one core: {rate / 1e6:.1f} M LOS/s "
                 f"{verdict(rate >= FWD_MIN_RATE)} ({short})")
    lines.append(f"  forward within {FWD_MAX_VS_SINCOS:.0f}x of numpy sin+cos: {t_fwd / t_sc:.2f}x "
                 f"{verdict(t_fwd <= FWD_MAX_VS_SINCOS * t_sc)} (vs sin+cos with out=: {t_fwd / t_sc_out:.2f}x)")
    lines.append(f"  inverse within {INV_MAX_VS_FWD:.0f}x of forward: {t_inv / n * 1e9:.2f} ns/pt = "
                 f"{t_inv / t_fwd:.2f}x {verdict(t_inv <= INV_MAX_VS_FWD * t_fwd)} ({short}; numpy path "
                 f"{t_inv_np / n * 1e9:.2f} ns/pt = {t_inv_np / t_fwd_np:.2f}x its forward)")
    lines.append(f"  memory, forward of {mem_n:,} points: peak {peak_f / 2**20:.0f} MiB vs output los "
                 f"{out_f / 2**20:.0f} MiB = {peak_f / out_f:.2f}x {verdict(peak_f <= MEM_MAX_VS_OUTPUT * out_f)}")
    lines.append(f"  memory, inverse of {mem_n:,} points: peak {peak_i / 2**20:.0f} MiB vs outputs beta, alpha "
                 f"{out_i / 2**20:.0f} MiB = {peak_i / out_i:.2f}x {verdict(peak_i <= MEM_MAX_VS_OUTPUT * out_i)}")
    lines.append(f"  memory, pointing_error of {mem_n:,} points: peak {peak_p / 2**20:.0f} MiB vs outputs total, ew, "
                 f"ns {out_p / 2**20:.0f} MiB = {peak_p / out_p:.2f}x {verdict(peak_p <= MEM_MAX_VS_OUTPUT * out_p)}")
    lines.append(f"  memory, earth_point of {mem_n:,} points: peak {peak_e / 2**20:.0f} MiB vs outputs lat, lon "
                 f"{out_e / 2**20:.0f} MiB = {peak_e / out_e:.2f}x {verdict(peak_e <= MEM_MAX_VS_OUTPUT * out_e)}")
    if t_floor is not None:
        lines.append(f"  (not a target) forward against the single-pass libm floor: {t_fwd / t_floor:.2f}x; "
                     f"numpy sin+cos against it: {t_sc / t_floor:.2f}x; inverse against it: {t_inv / t_floor:.2f}x")
    lines.append(f"  (not a target) {short} against the numpy path: forward {t_fwd_np / t_fwd:.2f}x, "
                 f"inverse {t_inv_np / t_inv:.2f}x as fast")

    # ---- inverse: error against run time -------------------------------------------------
    ew, ns = field_targets(n_err, rng)
    target_los = los_from_scan_angles(ew, ns)
    mirrors = {m: Mirror.named(m) for m in MODES}
    sgn = {m: ns_sign(mirrors[m]) for m in MODES}
    jinv = {m: linearisation(mirrors[m]) for m in MODES}
    luts = {(m, k): build_lut(mirrors[m], k) for m in MODES for k in (11, 41, 161)}

    methods = [("closed form: Mirror.inverse", lambda m, e, s: mirrors[m].inverse(e, s)),
               ("double angle (mech = optical/2)", lambda m, e, s: inv_double_angle(mirrors[m], e, s, sgn[m])),
               ("first-order linearisation (J at 0)", lambda m, e, s: inv_linear(jinv[m], e, s))]
    for k in (11, 41, 161):
        methods.append((f"lookup table {k}x{k}, bilinear", lambda m, e, s, k=k: inv_lut(luts[(m, k)], e, s)))
    for it in (1, 2, 3):
        methods.append((f"Newton from double angle, {it} iter",
                        lambda m, e, s, it=it: inv_newton(mirrors[m], e, s, sgn[m], it)))

    nt = min(n, 1_000_000)
    tew_t, tns_t = tew[:nt], tns[:nt]
    bt, at_ = beta[:nt], alpha[:nt]
    fns = {"forward": lambda: planar.forward(bt, at_).los}
    for name, fn in methods:
        fns[name] = lambda fn=fn: fn("planar", tew_t, tns_t)
    tm = best_times(fns, reps)  # interleaved, so "x fwd" compares like with like
    lines.append("")
    lines.append(f"Inverse over the 23° (E/W) x 21° (N/S) field: pointing error of forward(inverse(target)) "
                 f"against the target LOS, {ew.size:,} targets (corners and edge midpoints included); "
                 f"time on {nt:,} planar targets, best of {reps}, x fwd = against forward on as many points")
    head = "".join(f"{m + ' max':>12}{'rms':>10}" for m in MODES)
    lines.append(f"  {'method':<38}{head}{'ns/pt':>9}{'x fwd':>7}")
    for name, fn in methods:
        row = f"  {name:<38}"
        for m in MODES:
            b, a = fn(m, ew, ns)
            mx, rms = errors_urad(mirrors[m], b, a, target_los)
            row += f"{mx:12.4g}{rms:10.3g}"
        row += f"{tm[name] / nt * 1e9:9.1f}{tm[name] / tm['forward']:7.2f}"
        lines.append(row)
    lines.append("  (errors in µrad; 1 µrad ≈ 36 m at nadir from geostationary orbit)")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
