use super::*;
use crate::noise::SplitMix64;

fn random(n: usize, rng: &mut SplitMix64) -> Vec<f32> {
    (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect()
}

#[test]
fn packed_kernels_match_the_naive_reference_on_random_shapes() {
    let mut rng = SplitMix64::new(7);
    let shapes = [
        (1, 1, 1),
        (2, 3, 5),
        (13, 17, 33),
        (25, 300, 40),
        (3, 272, 136),
        (97, 520, 31),
        (2, 16, 16),
    ];
    for &(rows, inputs, outputs) in &shapes {
        let x = random(rows * inputs, &mut rng);
        let w = random(outputs * inputs, &mut rng);
        let b = random(outputs, &mut rng);
        let mut want = vec![0.0; rows * outputs];
        linear_naive(&x, rows, &w, &b, outputs, inputs, &mut want);
        let p = PackedLinear::pack(&w, &b, outputs, inputs);
        let tol = 1e-5 * (inputs as f32).sqrt() * 4.0;
        let mut fma: Option<Vec<f32>> = None;
        for path in KernelPath::supported() {
            let mut got = vec![f32::NAN; rows * outputs];
            linear(&x, rows, &p.with_path(path), &mut got);
            for i in 0..want.len() {
                assert!(
                    (got[i] - want[i]).abs() <= tol,
                    "{path} {rows}x{inputs}->{outputs} at {i}: {} vs {}",
                    got[i],
                    want[i]
                );
            }
            // AVX-512 and AVX2 run the same FMA chain per output: the same bits
            if path != KernelPath::Portable {
                assert_eq!(fma.get_or_insert_with(|| got.clone()), &got, "{path}");
            }
        }
        let mut port = vec![f32::NAN; rows * outputs];
        linear_portable(&x, rows, &p, &mut port);
        for i in 0..want.len() {
            assert!(
                (port[i] - want[i]).abs() <= tol,
                "portable {rows}x{inputs}->{outputs} at {i}"
            );
        }
        for o in 0..outputs.min(5) {
            assert_eq!(p.weight(o, inputs - 1), w[o * inputs + inputs - 1]);
        }
    }
}

#[test]
fn half_storage_is_bit_identical_for_half_representable_weights() {
    use crate::kernels::codec::{f16_to_f32, f32_to_f16};
    let mut rng = SplitMix64::new(11);
    for &(rows, inputs, outputs) in &[
        (1, 7, 5),
        (2, 300, 70),
        (3, 272, 136),
        (37, 520, 31),
        (130, 64, 96),
    ] {
        // weights as an f16 file holds them
        let w: Vec<f32> = random(outputs * inputs, &mut rng)
            .into_iter()
            .map(|v| f16_to_f32(f32_to_f16(v)))
            .collect();
        let p = PackedLinear::pack(&w, &random(outputs, &mut rng), outputs, inputs);
        assert!(p.fits_f16());
        let h = p.with_storage(WeightStorage::F16);
        assert_eq!(h.storage(), WeightStorage::F16);
        assert!(h.bytes() < p.bytes());
        let x = random(rows * inputs, &mut rng);
        let (mut a, mut b) = (vec![0.0; rows * outputs], vec![0.0; rows * outputs]);
        for path in KernelPath::supported() {
            linear(&x, rows, &p.with_path(path), &mut a);
            linear(&x, rows, &h.with_path(path), &mut b);
            assert_eq!(a, b, "{path} {rows}x{inputs}->{outputs}");
        }
        linear_portable(&x, rows, &p, &mut a);
        linear_portable(&x, rows, &h, &mut b);
        assert_eq!(a, b, "portable {rows}x{inputs}->{outputs}");
        assert_eq!(
            h.weight(outputs - 1, inputs - 1),
            p.weight(outputs - 1, inputs - 1)
        );
        assert_eq!(h.with_storage(WeightStorage::F32), p);
    }
    // f32 weights that are not halves round to the nearest half
    let p = PackedLinear::pack(&[0.1, 1.0 / 3.0], &[0.0], 1, 2);
    assert!(!p.fits_f16());
    let h = p.with_storage(WeightStorage::F16);
    assert!((h.weight(0, 0) - 0.1).abs() < 1e-4 && h.weight(0, 0) != 0.1);
}

#[test]
fn a_portable_layer_runs_the_portable_tile_whatever_the_cpu() {
    let mut rng = SplitMix64::new(9);
    for &(rows, inputs, outputs) in &[(1, 300, 136), (2, 272, 70), (37, 64, 96)] {
        let p = PackedLinear::pack(
            &random(outputs * inputs, &mut rng),
            &random(outputs, &mut rng),
            outputs,
            inputs,
        );
        assert_eq!((p.inputs(), p.outputs()), (inputs, outputs));
        let q = p.with_path(KernelPath::Portable);
        assert_eq!(
            (q.path(), p.path()),
            (KernelPath::Portable, KernelPath::Auto)
        );
        let x = random(rows * inputs, &mut rng);
        let (mut a, mut b) = (vec![0.0; rows * outputs], vec![0.0; rows * outputs]);
        linear(&x, rows, &q, &mut a);
        linear_portable(&x, rows, &p, &mut b);
        assert_eq!(a, b, "{rows}x{inputs}->{outputs}");
        // half storage keeps the path
        assert_eq!(
            q.with_storage(WeightStorage::F16).path(),
            KernelPath::Portable
        );
    }
}

#[test]
#[should_panic(expected = "linear: x holds")]
fn a_row_count_that_overflows_is_refused_not_wrapped() {
    // rows * inputs wraps to a small number in release builds: the check must not pass
    let p = PackedLinear::pack(&[1.0; 4], &[0.0; 2], 2, 2);
    let mut y = vec![0.0; 4];
    linear(&[1.0; 4], usize::MAX / 2 + 2, &p, &mut y);
}

#[test]
fn the_microkernel_peak_is_positive_on_every_path() {
    let now = std::time::Instant::now;
    for path in KernelPath::supported() {
        let g = sgemm_peak_gflops(path, 3, now, |t: &std::time::Instant| {
            t.elapsed().as_secs_f64()
        });
        assert!(g.is_finite() && g > 0.0, "{path}: {g}");
    }
}

#[test]
#[should_panic(expected = "weight(0, 2)")]
fn reading_a_weight_past_the_inputs_panics_instead_of_reading_another_row() {
    let p = PackedLinear::pack(&[1.0; 4], &[0.0; 2], 2, 2);
    let _ = p.weight(0, 2);
}

#[cfg(debug_assertions)]
#[test]
#[should_panic(expected = "tile invariant")]
fn a_wide_tile_with_more_than_small_rows_trips_the_debug_assert() {
    let p = PackedLinear::pack(&vec![0.5; 64 * 8], &[0.0; 64], 64, 8);
    let (x, mut y) = (vec![1.0f32; MR * 8], vec![0.0f32; MR * 64]);
    let (bp, _) = p.panel_ptr();
    let t = Tile {
        a: x.as_ptr(),
        lda: 8,
        b: bp,
        half: false,
        bstride: 8 * LANES,
        kc: 8,
        c: y.as_mut_ptr(),
        ldc: 64,
        n: 64,
        bias: p.bias.as_ptr(),
        first: true,
    };
    // SAFETY: the buffers hold an MR x 64 x 8 tile; the debug assertion fires before any access.
    unsafe { dispatch(t, MR, KernelPath::Portable) };
}

#[test]
fn each_row_is_bit_identical_whatever_the_batch() {
    let mut rng = SplitMix64::new(3);
    let (inputs, outputs) = (600, 70);
    let w = PackedLinear::pack(
        &random(outputs * inputs, &mut rng),
        &random(outputs, &mut rng),
        outputs,
        inputs,
    );
    let rows = 131;
    let x = random(rows * inputs, &mut rng);
    for path in KernelPath::supported() {
        let w = w.with_path(path);
        let mut all = vec![0.0; rows * outputs];
        linear(&x, rows, &w, &mut all);
        for r in [0, 5, 12, 95, 96, 130] {
            for n in [1, 2, 3, 4, 7] {
                // row r as the first of a batch of n (rows past the end wrap to the start)
                let xs: Vec<f32> = (0..n)
                    .flat_map(|i| x[((r + i) % rows) * inputs..][..inputs].to_vec())
                    .collect();
                let mut some = vec![0.0; n * outputs];
                linear(&xs, n, &w, &mut some);
                assert_eq!(
                    some[..outputs],
                    all[r * outputs..(r + 1) * outputs],
                    "{path} row {r} in a batch of {n}"
                );
            }
        }
    }
}
