use super::*;
use crate::kernels::codec::{f32_to_f16, quantize_i8_portable};
use crate::noise::SplitMix64;

#[test]
fn cached_ring_matches_full_recomputation() {
    let mut rng = SplitMix64::new(21);
    for &(t_len, e, heads, window) in
        &[(1, 4, 1, 1), (9, 12, 3, 4), (30, 34, 2, 7), (20, 16, 4, 64)]
    {
        let mut r = |n: usize| (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect::<Vec<f32>>();
        let (q, k, v) = (r(t_len * e), r(t_len * e), r(t_len * e));
        let mut want = vec![0.0; t_len * e];
        attention_naive(&q, &k, &v, t_len, e, heads, window, &mut want);
        let cap = window;
        let (mut kc, mut vc) = (vec![0.0; cap * e], vec![0.0; cap * e]);
        let mut scores = vec![0.0; cap];
        let mut out = vec![0.0; e];
        for t in 0..t_len {
            let slot = t % cap;
            kc[slot * e..(slot + 1) * e].copy_from_slice(&k[t * e..(t + 1) * e]);
            vc[slot * e..(slot + 1) * e].copy_from_slice(&v[t * e..(t + 1) * e]);
            let n = (t + 1).min(cap);
            let mut first = None;
            for path in KernelPath::supported() {
                attend_cached(
                    &q[t * e..(t + 1) * e],
                    &kc,
                    &vc,
                    cap,
                    n,
                    slot,
                    heads,
                    &mut out,
                    &mut scores,
                    path,
                );
                for i in 0..e {
                    assert!(
                        (out[i] - want[t * e + i]).abs() < 1e-5,
                        "{path} T{t_len} E{e} W{window} t{t} i{i}"
                    );
                }
                // one portable loop compiled per path: the same bits on every path
                assert_eq!(first.get_or_insert_with(|| out.clone()), &out, "{path}");
            }
        }
    }
}

/// Replaces the tokens `x (T, E)` by what a `storage` cache holds of them (F16: rounded to halves,
/// I8: quantised and read back); returns the I8 bytes and half scales `(T, heads)` (empty else).
fn as_cached(storage: KvStorage, x: &mut [f32], e: usize, heads: usize) -> (Vec<i8>, Vec<u16>) {
    let t_len = x.len() / e;
    let (mut x8, mut s8) = (Vec::new(), Vec::new());
    match storage {
        KvStorage::F32 => {}
        KvStorage::F16 => x.iter_mut().for_each(|v| *v = f16_to_f32(f32_to_f16(*v))),
        KvStorage::I8 => {
            (x8, s8) = (vec![0i8; t_len * e], vec![0u16; t_len * heads]);
            for t in 0..t_len {
                let (row, sc) = (
                    &mut x8[t * e..(t + 1) * e],
                    &mut s8[t * heads..(t + 1) * heads],
                );
                quantize_i8(&x[t * e..(t + 1) * e], heads, row, sc, KernelPath::Auto);
                for i in 0..e {
                    x[t * e + i] = row[i] as f32 * f16_to_f32(sc[i / (e / heads)]);
                }
            }
        }
    }
    (x8, s8)
}

/// Rolls a ring cache of `t_len` tokens through `attend` (f32 or f16 storage) and compares every
/// step with the naive recomputation over the stored (for f16: rounded) keys and values.
#[allow(clippy::too_many_arguments)]
fn check_ring(
    storage: KvStorage,
    path: KernelPath,
    t_len: usize,
    e: usize,
    heads: usize,
    window: usize,
    seed: u64,
) {
    let mut rng = SplitMix64::new(seed);
    let mut r = |n: usize| (0..n).map(|_| rng.uniform(-2.0, 2.0)).collect::<Vec<f32>>();
    let (q, mut k, mut v) = (r(t_len * e), r(t_len * e), r(t_len * e));
    let (k8, ks8) = as_cached(storage, &mut k, e, heads);
    let (v8, vs8) = as_cached(storage, &mut v, e, heads);
    let mut want = vec![0.0; t_len * e];
    attention_naive(&q, &k, &v, t_len, e, heads, window, &mut want);
    let cap = window;
    let (mut ki, mut vi) = (vec![0i8; cap * e], vec![0i8; cap * e]);
    let (mut kis, mut vis) = (vec![0u16; heads * cap], vec![0u16; heads * cap]);
    let (mut kc, mut vc) = (vec![0.0f32; cap * e], vec![0.0f32; cap * e]);
    let (mut kh, mut vh) = (vec![0u16; cap * e], vec![0u16; cap * e]);
    let mut scores = vec![0.0; heads * cap];
    let mut widen = vec![0.0; 2 * cap * e];
    let mut out = vec![0.0; e];
    for t in 0..t_len {
        let slot = t % cap;
        let (ks, vs) = (&k[t * e..(t + 1) * e], &v[t * e..(t + 1) * e]);
        let n = (t + 1).min(cap);
        let qt = &q[t * e..(t + 1) * e];
        match storage {
            KvStorage::F32 => {
                kc[slot * e..(slot + 1) * e].copy_from_slice(ks);
                vc[slot * e..(slot + 1) * e].copy_from_slice(vs);
                attend_cached(
                    qt,
                    &kc,
                    &vc,
                    cap,
                    n,
                    slot,
                    heads,
                    &mut out,
                    &mut scores,
                    path,
                );
            }
            KvStorage::F16 => {
                store_f16(ks, &mut kh[slot * e..(slot + 1) * e], path);
                store_f16(vs, &mut vh[slot * e..(slot + 1) * e], path);
                let (wk, wv) = widen.split_at_mut(cap * e);
                load_f16(&kh, wk, path);
                load_f16(&vh, wv, path);
                attend_cached(qt, wk, wv, cap, n, slot, heads, &mut out, &mut scores, path);
            }
            KvStorage::I8 => {
                ki[slot * e..(slot + 1) * e].copy_from_slice(&k8[t * e..(t + 1) * e]);
                vi[slot * e..(slot + 1) * e].copy_from_slice(&v8[t * e..(t + 1) * e]);
                for h in 0..heads {
                    kis[h * cap + slot] = ks8[t * heads + h];
                    vis[h * cap + slot] = vs8[t * heads + h];
                }
                let (wk, wv) = widen.split_at_mut(cap * e);
                dequantize_i8(&ki, &kis, heads, cap, wk);
                dequantize_i8(&vi, &vis, heads, cap, wv);
                attend_cached(qt, wk, wv, cap, n, slot, heads, &mut out, &mut scores, path);
            }
        }
        for i in 0..e {
            assert!(
                (out[i] - want[t * e + i]).abs() < 2e-5,
                "{storage:?} {path} T{t_len} E{e} H{heads} W{window} t{t} i{i}: {} vs {}",
                out[i],
                want[t * e + i]
            );
        }
    }
}

#[test]
fn slot_major_ring_and_f16_and_i8_caches_match_the_recomputation() {
    // the slot-major layout and its portable loop (compiled for AVX-512 where the CPU has it), f16
    // widened and i8 dequantised first; the ring wraps in every case with t_len > window
    for storage in KvStorage::ALL {
        for &(t_len, e, heads, window) in &[
            (70, 64, 4, 64), // the shipped Transformer's sizes
            (10, 32, 2, 8),
            (5, 16, 1, 3),
            (40, 128, 8, 16),
            (12, 48, 3, 5), // 3 heads of 16: no const-head kernel, the portable loop
            (9, 12, 3, 4),  // heads of 4: portable (f16: widened to f32 first)
        ] {
            for path in KernelPath::supported() {
                check_ring(storage, path, t_len, e, heads, window, 7 + t_len as u64);
            }
        }
    }
}

/// As [`check_ring`] for the blocked layout: the ring puts position `t` in slot `t % window` of a
/// window of [`blocked_cap`] slots, keys blocked; `path` `None` runs the portable loop itself,
/// else [`attend_blocked`] on that path (the AVX-512 or AVX2 kernel where [`blocked_supported`]).
/// Returns every step's output.
fn check_blocked_ring(
    storage: KvStorage,
    path: Option<KernelPath>,
    (t_len, e, heads, window): (usize, usize, usize, usize),
    seed: u64,
) -> Vec<f32> {
    let portable = path.is_none();
    let path = path.unwrap_or(KernelPath::Portable);
    let mut outs = Vec::with_capacity(t_len * e);
    let mut rng = SplitMix64::new(seed);
    let mut r = |n: usize| (0..n).map(|_| rng.uniform(-2.0, 2.0)).collect::<Vec<f32>>();
    let (q, mut k, mut v) = (r(t_len * e), r(t_len * e), r(t_len * e));
    let (k8, ks8) = as_cached(storage, &mut k, e, heads);
    let (v8, vs8) = as_cached(storage, &mut v, e, heads);
    let mut want = vec![0.0; t_len * e];
    attention_naive(&q, &k, &v, t_len, e, heads, window, &mut want);
    let cap = blocked_cap(window);
    let (mut ki, mut vi) = (vec![0x55i8; cap * e], vec![0x55i8; cap * e]);
    let (mut kis, mut vis) = (vec![0x7e00u16; heads * cap], vec![0x7e00u16; heads * cap]);
    // stale values in every slot: the kernel must read only slots 0 .. n
    let (mut kc, mut vc) = (vec![f32::NAN; cap * e], vec![f32::NAN; cap * e]);
    let (mut kh, mut vh) = (vec![0x7e00u16; cap * e], vec![0x7e00u16; cap * e]);
    let mut scores = vec![0.0; heads * cap];
    let mut out = vec![0.0; e];
    for t in 0..t_len {
        let slot = t % window;
        let (ks, vs) = (&k[t * e..(t + 1) * e], &v[t * e..(t + 1) * e]);
        let n = (t + 1).min(window);
        let qt = &q[t * e..(t + 1) * e];
        match storage {
            KvStorage::F32 => {
                put_blocked_key(ks, slot, &mut kc);
                vc[slot * e..(slot + 1) * e].copy_from_slice(vs);
                if portable {
                    let kk = |j, d| kc[blocked_key_index(j, d, e)];
                    let vv = |j, d| vc[j * e + d];
                    blocked_portable(qt, cap, n, heads, &mut out, &mut scores, kk, vv);
                } else {
                    attend_blocked(
                        qt,
                        &kc,
                        &vc,
                        cap,
                        n,
                        heads,
                        &mut out,
                        &mut scores,
                        Ahead::NONE,
                        path,
                    );
                }
            }
            KvStorage::F16 => {
                let mut h = vec![0u16; e];
                store_f16(ks, &mut h, path);
                put_blocked_key(&h, slot, &mut kh);
                store_f16(vs, &mut vh[slot * e..(slot + 1) * e], path);
                if portable {
                    let kk = |j, d| f16_to_f32(kh[blocked_key_index(j, d, e)]);
                    let vv = |j, d| f16_to_f32(vh[j * e + d]);
                    blocked_portable(qt, cap, n, heads, &mut out, &mut scores, kk, vv);
                } else {
                    attend_blocked(
                        qt,
                        &kh,
                        &vh,
                        cap,
                        n,
                        heads,
                        &mut out,
                        &mut scores,
                        Ahead::NONE,
                        path,
                    );
                }
            }
            KvStorage::I8 => {
                put_blocked_key(&k8[t * e..(t + 1) * e], slot, &mut ki);
                vi[slot * e..(slot + 1) * e].copy_from_slice(&v8[t * e..(t + 1) * e]);
                for h in 0..heads {
                    kis[h * cap + slot] = ks8[t * heads + h];
                    vis[h * cap + slot] = vs8[t * heads + h];
                }
                if portable {
                    let hd = e / heads;
                    let kk = |j, d| {
                        ki[blocked_key_index(j, d, e)] as f32 * f16_to_f32(kis[(d / hd) * cap + j])
                    };
                    let vv = |j, d| vi[j * e + d] as f32 * f16_to_f32(vis[(d / hd) * cap + j]);
                    blocked_portable(qt, cap, n, heads, &mut out, &mut scores, kk, vv);
                } else {
                    attend_blocked_i8(
                        qt,
                        &ki,
                        &kis,
                        &vi,
                        &vis,
                        cap,
                        n,
                        heads,
                        &mut out,
                        &mut scores,
                        Ahead::NONE,
                        path,
                    );
                }
            }
        }
        for i in 0..e {
            assert!(
                (out[i] - want[t * e + i]).abs() < 2e-5,
                "{storage:?} portable {portable} {path} T{t_len} E{e} H{heads} W{window} t{t} i{i}: {} vs {}",
                out[i],
                want[t * e + i]
            );
        }
        outs.extend_from_slice(&out);
    }
    outs
}

#[test]
fn blocked_kernel_matches_the_recomputation() {
    // the AVX-512 and AVX2 kernels (1, 2, 4, 8 heads of 16 where the CPU has them) and the
    // portable loop over the same layout; windows that are and are not whole key blocks, every
    // ring wrapping. The two SIMD kernels give the same bits.
    let paths: Vec<Option<KernelPath>> = KernelPath::supported()
        .into_iter()
        .map(Some)
        .chain([None])
        .collect();
    for storage in KvStorage::ALL {
        for (i, &case) in [
            (70, 64, 4, 64), // the shipped Transformer's sizes
            (45, 64, 4, 20), // 2 blocks, the second partly used
            (10, 32, 2, 8),
            (5, 16, 1, 3),
            (40, 128, 8, 16),
            (9, 12, 3, 4), // heads of 4: the portable loop always
        ]
        .iter()
        .enumerate()
        {
            let mut simd: Option<Vec<f32>> = None;
            for &path in &paths {
                let out = check_blocked_ring(storage, path, case, 40 + i as u64);
                if path.is_some_and(|p| blocked_supported(case.1, case.2, p)) {
                    let first = simd.get_or_insert_with(|| out.clone());
                    assert!(
                        first
                            .iter()
                            .zip(&out)
                            .all(|(a, b)| a.to_bits() == b.to_bits()),
                        "{storage:?} {case:?}: {path:?} bits differ from the other SIMD kernel"
                    );
                }
            }
        }
    }
}

#[test]
#[should_panic(expected = "attend_blocked: window")]
fn a_blocked_window_whose_sizes_overflow_is_refused_not_wrapped() {
    // heads 2 x cap 2^63 wraps to 0 in release builds: empty slices must not pass
    let cap = 1usize << 63;
    let (mut out, mut scores) = (vec![0.0f32; 32], vec![]);
    attend_blocked::<f32>(
        &[0.0; 32],
        &[],
        &[],
        cap,
        1,
        2,
        &mut out,
        &mut scores,
        Ahead::NONE,
        KernelPath::Auto,
    );
}

#[test]
fn overflowing_sizes_are_refused_on_every_path_and_storage() {
    let cap = 1usize << 63;
    for path in KernelPath::supported() {
        let f32_case = std::panic::catch_unwind(|| {
            let (mut out, mut scores) = (vec![0.0f32; 32], vec![]);
            attend_blocked::<f32>(
                &[0.0; 32],
                &[],
                &[],
                cap,
                1,
                2,
                &mut out,
                &mut scores,
                Ahead::NONE,
                path,
            );
        });
        let f16_case = std::panic::catch_unwind(|| {
            let (mut out, mut scores) = (vec![0.0f32; 32], vec![]);
            attend_blocked::<u16>(
                &[0.0; 32],
                &[],
                &[],
                cap,
                1,
                2,
                &mut out,
                &mut scores,
                Ahead::NONE,
                path,
            );
        });
        let i8_case = std::panic::catch_unwind(|| {
            let (mut out, mut scores) = (vec![0.0f32; 32], vec![0.0f32; 64]);
            // windows long enough for a 16-slot cap, scales claimed for 2^63 slots
            let (k, v) = (vec![0i8; 16 * 32], vec![0i8; 16 * 32]);
            attend_blocked_i8(
                &[0.0; 32],
                &k,
                &[],
                &v,
                &[],
                cap,
                1,
                2,
                &mut out,
                &mut scores,
                Ahead::NONE,
                path,
            );
        });
        let cached = std::panic::catch_unwind(|| {
            let (mut out, mut scores) = (vec![0.0f32; 32], vec![0.0f32; 4]);
            attend_cached(
                &[0.0; 32],
                &[],
                &[],
                1 << 60,
                1,
                0,
                2,
                &mut out,
                &mut scores,
                path,
            );
        });
        let deq = std::panic::catch_unwind(|| {
            let mut dst = vec![0.0f32; 32];
            dequantize_i8(&[0i8; 32], &[], 2, 1 << 63, &mut dst);
        });
        for (what, r) in [
            ("f32", f32_case),
            ("f16", f16_case),
            ("i8", i8_case),
            ("cached", cached),
            ("dequantize", deq),
        ] {
            assert!(r.is_err(), "{path} {what}: overflowing sizes were accepted");
        }
    }
}

#[test]
fn i8_quantisation_rounds_within_half_a_step_and_both_paths_agree() {
    let mut rng = SplitMix64::new(9);
    for &(e, heads) in &[(64, 4), (16, 1), (128, 8), (12, 3)] {
        for case in 0..40 {
            let mag = 10f32.powi(case % 13 - 8); // 1e-8 .. 1e4
            let mut x: Vec<f32> = (0..e).map(|_| rng.uniform(-1.0, 1.0) * mag).collect();
            match case {
                0 => x.fill(0.0),
                1 => x[3] = f32::NAN,
                2 => x[0] = 3e7, // beyond a half scale's range: saturates
                _ => {}
            }
            let (mut a, mut sa) = (vec![0i8; e], vec![0u16; heads]);
            let (mut b, mut sb) = (vec![0i8; e], vec![0u16; heads]);
            quantize_i8_portable(&x, heads, &mut b, &mut sb);
            for path in KernelPath::supported() {
                quantize_i8(&x, heads, &mut a, &mut sa, path);
                assert_eq!(
                    (&a, &sa),
                    (&b, &sb),
                    "{path} e {e} heads {heads} case {case}"
                );
            }
            let d = e / heads;
            for h in 0..heads {
                let s = f16_to_f32(sa[h]);
                let xh = &x[h * d..(h + 1) * d];
                let amax = xh.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                for (i, &v) in xh.iter().enumerate() {
                    let got = a[h * d + i] as f32 * s;
                    if v.is_nan() {
                        assert_eq!(a[h * d + i], 0);
                    } else if case != 2 && amax / 127.0 > 6.2e-5 {
                        // normal half scales: off by at most half a step (and the scale's rounding)
                        assert!((got - v).abs() <= 0.5 * s + amax * 1e-3, "{v} -> {got}");
                    } else {
                        assert_ne!(a[h * d + i], i8::MIN); // the clamp keeps -127 ..= 127
                    }
                }
            }
        }
    }
}

#[test]
fn blocked_key_index_is_a_bijection_of_the_window() {
    for &(cap, e) in &[(16, 16), (64, 64), (32, 12)] {
        let mut seen = vec![false; cap * e];
        for slot in 0..cap {
            for d in 0..e {
                let i = blocked_key_index(slot, d, e);
                assert!(!seen[i], "cap {cap} e {e}: slot {slot} d {d} collides");
                seen[i] = true;
            }
        }
    }
}

#[test]
fn load_f16_widens_like_the_scalar_conversion() {
    let src: Vec<u16> = (0..77u16).map(|i| i.wrapping_mul(851)).collect();
    for path in KernelPath::supported() {
        let mut got = vec![0.0f32; src.len()];
        load_f16(&src, &mut got, path);
        for (g, &h) in got.iter().zip(&src) {
            let want = f16_to_f32(h);
            assert!(
                g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                "{path} {h:#x}"
            );
        }
    }
}

#[test]
fn store_f16_rounds_like_the_scalar_conversion() {
    let mut rng = SplitMix64::new(3);
    let src: Vec<f32> = (0..77)
        .map(|i| rng.uniform(-1.0, 1.0) * 10f32.powi(i % 9 - 4))
        .collect();
    for path in KernelPath::supported() {
        let mut got = vec![0u16; src.len()];
        store_f16(&src, &mut got, path);
        for (g, &x) in got.iter().zip(&src) {
            assert_eq!(*g, f32_to_f16(x), "{path} {x}");
        }
    }
}
