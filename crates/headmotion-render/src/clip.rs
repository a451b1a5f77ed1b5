//! Clipping of segments and polygons to an axis-aligned rectangle, in `f64`.
//!
//! The drawing code clips every segment to the canvas grown by the ink's reach before handing
//! it to tiny-skia, so tiny-skia only ever sees coordinates a few pixels outside the canvas, however
//! far off (up to `f32::MAX` times the scale) a landmark lies.

/// Axis-aligned rectangle `[x0, x1] x [y0, y1]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Rect {
    pub(crate) x0: f64,
    pub(crate) y0: f64,
    pub(crate) x1: f64,
    pub(crate) y1: f64,
}

impl Rect {
    #[inline]
    pub(crate) fn contains(&self, p: [f64; 2]) -> bool {
        p[0] >= self.x0 && p[0] <= self.x1 && p[1] >= self.y0 && p[1] <= self.y1
    }

    /// `p` moved into the rectangle. The clipped ends of a segment (and the vertices of a clipped
    /// polygon) lie on or in it up to rounding, and that rounding grows with the segment's length:
    /// between two points 1e31 and 1e13 off the same side, `a + t (b - a)` cannot tell the far end
    /// from the rectangle's edge. Clamping keeps what reaches the rasteriser inside whatever the
    /// input.
    #[inline]
    pub(crate) fn clamp(&self, p: [f64; 2]) -> [f64; 2] {
        [p[0].clamp(self.x0, self.x1), p[1].clamp(self.y0, self.y1)]
    }
}

/// Liang-Barsky: the part `[t0, t1]` (`0 <= t0 <= t1 <= 1`) of the segment `a + t (b - a)` that
/// lies inside `r`, or `None` when it misses.
///
/// For each edge, with `d = b - a`: `p_k t <= q_k` where
/// `(p, q) = (-dx, ax - x0), (dx, x1 - ax), (-dy, ay - y0), (dy, y1 - ay)`.
pub(crate) fn clip_segment(a: [f64; 2], b: [f64; 2], r: &Rect) -> Option<(f64, f64)> {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let edges = [
        (-d[0], a[0] - r.x0),
        (d[0], r.x1 - a[0]),
        (-d[1], a[1] - r.y0),
        (d[1], r.y1 - a[1]),
    ];
    for (p, q) in edges {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    Some((t0, t1))
}

/// Point `a + t (b - a)`.
#[inline]
pub(crate) fn lerp(a: [f64; 2], b: [f64; 2], t: f64) -> [f64; 2] {
    [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
}

/// Sutherland-Hodgman: clips the closed polygon `poly` to `r` into `out` (cleared first). The
/// result is the polygon's intersection with the rectangle (exact for convex polygons; for
/// concave ones it may add zero-area edges along the border, which fill nothing).
pub(crate) fn clip_polygon(poly: &[[f64; 2]], r: &Rect, out: &mut Vec<[f64; 2]>) {
    out.clear();
    out.extend_from_slice(poly);
    let mut tmp = Vec::with_capacity(poly.len() + 8);
    // (axis, bound, keep_greater)
    for (axis, bound, keep_ge) in [
        (0, r.x0, true),
        (0, r.x1, false),
        (1, r.y0, true),
        (1, r.y1, false),
    ] {
        tmp.clear();
        let inside = |p: &[f64; 2]| {
            if keep_ge {
                p[axis] >= bound
            } else {
                p[axis] <= bound
            }
        };
        for i in 0..out.len() {
            let cur = out[i];
            let prev = out[(i + out.len() - 1) % out.len()];
            let (ci, pi) = (inside(&cur), inside(&prev));
            if ci != pi {
                let t = (bound - prev[axis]) / (cur[axis] - prev[axis]);
                let mut x = lerp(prev, cur, t);
                x[axis] = bound;
                tmp.push(x);
            }
            if ci {
                tmp.push(cur);
            }
        }
        std::mem::swap(out, &mut tmp);
        if out.is_empty() {
            return;
        }
    }
    for p in out.iter_mut() {
        *p = r.clamp(*p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tiny deterministic generator for test data.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn coord(&mut self) -> f64 {
            let u = self.next();
            // mostly near the rectangle, sometimes very far away
            if u < 0.1 {
                (self.next() - 0.5) * 1e30
            } else {
                (self.next() - 0.5) * 40.0
            }
        }
    }

    const R: Rect = Rect {
        x0: -5.0,
        y0: -3.0,
        x1: 7.0,
        y1: 9.0,
    };

    /// Naive reference: sample the segment densely and compare with the clipped interval.
    #[test]
    fn segment_clip_matches_dense_sampling() {
        let mut g = Lcg(7);
        for _ in 0..2000 {
            let a = [g.coord(), g.coord()];
            let b = [g.coord(), g.coord()];
            let clip = clip_segment(a, b, &R);
            let n = 4000;
            for k in 0..=n {
                let t = k as f64 / n as f64;
                let p = lerp(a, b, t);
                let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2))
                    .sqrt()
                    .max(1.0);
                let tol = 1e-9 * len.max(1e3);
                let in_grown = Rect {
                    x0: R.x0 - tol,
                    y0: R.y0 - tol,
                    x1: R.x1 + tol,
                    y1: R.y1 + tol,
                }
                .contains(p);
                let in_shrunk = Rect {
                    x0: R.x0 + tol,
                    y0: R.y0 + tol,
                    x1: R.x1 - tol,
                    y1: R.y1 - tol,
                }
                .contains(p);
                match clip {
                    Some((t0, t1)) => {
                        let eps = 1e-9;
                        if t < t0 - eps || t > t1 + eps {
                            assert!(
                                !in_shrunk,
                                "a={a:?} b={b:?} t={t} outside [{t0},{t1}] but inside"
                            );
                        } else {
                            assert!(in_grown, "a={a:?} b={b:?} t={t} in [{t0},{t1}] but outside");
                        }
                    }
                    None => assert!(!in_shrunk, "a={a:?} b={b:?} t={t}: missed but inside"),
                }
            }
        }
    }

    #[test]
    fn segment_inside_is_untouched() {
        assert_eq!(clip_segment([0.0, 0.0], [1.0, 2.0], &R), Some((0.0, 1.0)));
        assert_eq!(clip_segment([100.0, 0.0], [101.0, 2.0], &R), None);
        // a vertical segment crossing the whole rectangle
        let (t0, t1) = clip_segment([0.0, -1e30], [0.0, 1e30], &R).unwrap();
        let (a, b) = (
            lerp([0.0, -1e30], [0.0, 1e30], t0),
            lerp([0.0, -1e30], [0.0, 1e30], t1),
        );
        assert!((a[1] - R.y0).abs() < 1e-6 * 1e30 && (b[1] - R.y1).abs() < 1e-6 * 1e30);
    }

    fn area(p: &[[f64; 2]]) -> f64 {
        let mut s = 0.0;
        for i in 0..p.len() {
            let (a, b) = (p[i], p[(i + 1) % p.len()]);
            s += a[0] * b[1] - b[0] * a[1];
        }
        0.5 * s
    }

    /// Naive reference for convex polygons: the clipped area equals the area of the grid cells
    /// whose centres lie in both the polygon and the rectangle.
    #[test]
    fn polygon_clip_area_matches_grid_count() {
        let mut g = Lcg(11);
        let mut out = Vec::new();
        for _ in 0..50 {
            // a random convex polygon: points on an ellipse
            let (cx, cy) = (g.next() * 20.0 - 8.0, g.next() * 20.0 - 8.0);
            let (rx, ry) = (1.0 + g.next() * 8.0, 1.0 + g.next() * 8.0);
            let poly: Vec<[f64; 2]> = (0..9)
                .map(|k| {
                    let a = k as f64 / 9.0 * std::f64::consts::TAU;
                    [cx + rx * a.cos(), cy + ry * a.sin()]
                })
                .collect();
            clip_polygon(&poly, &R, &mut out);
            let got = area(&out).abs();
            // grid estimate
            let step = 0.05;
            let mut count = 0usize;
            let inside_poly = |p: [f64; 2]| {
                (0..poly.len()).all(|i| {
                    let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0.0
                })
            };
            let mut y = R.y0 + step / 2.0;
            while y < R.y1 {
                let mut x = R.x0 + step / 2.0;
                while x < R.x1 {
                    if inside_poly([x, y]) {
                        count += 1;
                    }
                    x += step;
                }
                y += step;
            }
            let want = count as f64 * step * step;
            // midpoint sampling misses at most a band of half a step along the boundary
            let perimeter: f64 = (0..out.len())
                .map(|i| {
                    let (a, b) = (out[i], out[(i + 1) % out.len()]);
                    ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt()
                })
                .sum();
            let tol = 0.5 * step * perimeter + 1e-9;
            assert!(
                (got - want).abs() <= tol,
                "got {got} want {want} tol {tol} poly {poly:?} out {out:?}"
            );
        }
    }
}
