"""The project's one PRNG: SplitMix64 hashes and the counter-based normals drawn from them (SPEC 9.7).

Stateless and keyed, so Python and the crate draw the same latent, slow-layer and activity numbers for the
same row keys: :func:`latent_key` (a row's key from the run seed), :func:`domain_keys` (one independent key
per optional process), :func:`latent_normals` (standard normals of a knot).
"""
from __future__ import annotations

import numpy as np


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser (Steele et al. 2014) of ``uint64`` values, elementwise (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = np.asarray(x, np.uint64) + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def domain_keys(keys, domain: int) -> np.ndarray:
    """The keys ``mix(k ^ domain)`` of rows with latent keys ``keys (B,) uint64``: one independent key per
    row for each optional process (the slow layer, SPEC 9.8; the activity envelope, 9.9)."""
    return splitmix64(np.asarray(keys, np.uint64) ^ np.uint64(domain))


def latent_key(seed: int, row: int) -> np.uint64:
    """The latent key of row ``row`` of a run seeded ``seed`` (SPEC 9.7; the crate computes the same)."""
    s = splitmix64(np.array([int(seed) & 0xFFFFFFFFFFFFFFFF], np.uint64))
    with np.errstate(over="ignore"):
        return splitmix64(s + np.uint64(row))[0]


def latent_normals(keys: np.ndarray, knot: int, channels: int) -> np.ndarray:
    """Counter-based standard normals ``(B, L)`` f32: knot ``knot`` of rows with ``keys (B,) uint64``
    (Box-Muller on two SplitMix64 hashes of ``(key, 2 (knot L + c) + {0, 1})``); stateless, so Python
    and the crate draw the same latent for the same key."""
    keys = np.asarray(keys, np.uint64)[:, None]
    idx = np.uint64(knot) * np.uint64(channels) + np.arange(channels, dtype=np.uint64)[None]
    with np.errstate(over="ignore"):
        a = splitmix64(keys ^ splitmix64(np.uint64(2) * idx))
        b = splitmix64(keys ^ splitmix64(np.uint64(2) * idx + np.uint64(1)))
    u1 = ((a >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0 ** -53
    u2 = (b >> np.uint64(11)).astype(np.float64) * 2.0 ** -53
    return (np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)).astype(np.float32)
