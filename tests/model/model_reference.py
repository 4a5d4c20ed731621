"""An independent, slow implementation of docs/architecture.md §3 for the tests: the paper's matrices
(eqs. 1-5) per point, P = C M Cᵀ with C = R_Q(β) R_a(α) built by Rodrigues' formula."""
import math

import numpy as np


def rot(axis, angle):
    u = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def reference(outer, inner, normal, beta, alpha, beta0=0.0, alpha0=0.0):
    """(los, ew, ns, rotation) of one pose by full matrix products."""
    n0 = np.asarray(normal, float) / np.linalg.norm(normal)
    M = np.eye(3) - 2 * np.outer(n0, n0)
    C = rot(outer, beta + beta0) @ rot(inner, alpha + alpha0)
    P = C @ M @ C.T
    s = P @ np.array([1.0, 0, 0])
    v = P @ np.array([0, 1.0, 0])
    return s, math.atan2(s[0], -s[1]), math.atan2(s[2], -s[1]), math.atan2(v[2], -v[0])


def mirror_reference(m, beta, alpha):
    return reference(m.outer_axis, m.inner_axis, m.rest_normal, beta, alpha, m.beta0, m.alpha0)
