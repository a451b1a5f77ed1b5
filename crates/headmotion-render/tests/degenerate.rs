//! Bad input never panics: it draws what it can or returns a named error.

mod common;

use common::reference_face;
use headmotion_render::tiny_skia::{Pixmap, PixmapMut};
use headmotion_render::{
    draw_face, new_canvas, render_crowd, render_face, render_grid, render_scene, render_strip,
    Coords, CrowdLayout, Error, Style, Viewport, MAX_SIDE,
};

const N: u32 = 96;

fn background(style: &Style) -> Pixmap {
    new_canvas(N, N, style.background).unwrap()
}

fn inked_pixels(p: &Pixmap, style: &Style) -> usize {
    let bg = background(style);
    p.pixels()
        .iter()
        .zip(bg.pixels())
        .filter(|(a, b)| a != b)
        .count()
}

#[test]
fn wrong_point_counts_are_errors() {
    let face = reference_face();
    for n in [0, 1, 67, 69, 136] {
        let pts = vec![[0.5f32; 2]; n];
        let e = render_face(N, N, &pts, Coords::Normalised, &Style::default()).unwrap_err();
        assert!(
            matches!(e, Error::WrongPointCount { got } if got == n),
            "{e}"
        );
    }
    let short = &face[..60];
    let e = render_grid(
        N,
        N,
        &[&face, short],
        None,
        Coords::Normalised,
        &Style::default(),
    )
    .unwrap_err();
    assert!(
        matches!(&e, Error::Face { index: 1, source } if matches!(**source, Error::WrongPointCount { got: 60 })),
        "{e}"
    );
    assert!(
        e.to_string()
            .starts_with("face 1: a face needs 68 landmarks"),
        "{e}"
    );
}

#[test]
fn all_nan_draws_only_the_background() {
    let style = Style::filled();
    let pts = [[f32::NAN; 2]; 68];
    for coords in [
        Coords::Normalised,
        Coords::Fit,
        Coords::Pixels {
            width: 10.0,
            height: 10.0,
        },
    ] {
        let p = render_face(N, N, &pts, coords, &style).unwrap();
        assert_eq!(inked_pixels(&p, &style), 0, "{coords:?}");
    }
}

#[test]
fn one_nan_point_only_removes_its_segments() {
    let style = Style::default();
    let face = reference_face();
    let full = render_face(N, N, &face, Coords::Normalised, &style).unwrap();
    let mut broken = face.clone();
    broken[8] = [f32::NAN, 0.7]; // the chin
    let p = render_face(N, N, &broken, Coords::Normalised, &style).unwrap();
    assert!(inked_pixels(&p, &style) > inked_pixels(&full, &style) / 2);
    assert!(inked_pixels(&p, &style) < inked_pixels(&full, &style));
    // everything above the chin's neighbours (points 7 and 9, y > 0.7) is unchanged
    let rows = (0.65 * N as f32) as usize;
    let w = N as usize;
    assert_eq!(&p.pixels()[..rows * w], &full.pixels()[..rows * w]);
}

#[test]
fn far_points_are_clipped_not_dropped() {
    let style = Style::default();
    let face = reference_face();
    for far in [-1e30f32, -f32::MAX, -1e7] {
        let mut f = face.clone();
        f[0] = [far, face[1][1]]; // the jaw start, far to the left at the height of point 1
        let p = render_face(N, N, &f, Coords::Normalised, &style).unwrap();
        // the segment 1 -> 0 reaches the left edge at about the height of point 1
        let y = (face[1][1] * N as f32) as u32;
        let inked = (y - 2..=y + 2).any(|yy| p.pixel(0, yy) != background(&style).pixel(0, yy));
        assert!(inked, "far = {far}");
    }
}

#[test]
fn infinite_and_huge_points_do_not_panic() {
    let face = reference_face();
    let values = [
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::MAX,
        f32::MIN,
        1e20,
        -1e20,
        f32::MIN_POSITIVE,
    ];
    for style in [
        Style::default(),
        Style::debug(),
        Style::filled(),
        Style::portrait(),
        Style::default().with_line_width(0.0),
    ] {
        for (k, &v) in values.iter().enumerate() {
            let mut f = face.clone();
            for i in (k % 5..68).step_by(5) {
                f[i] = if i % 2 == 0 { [v, 0.5] } else { [0.5, v] };
            }
            for coords in [
                Coords::Normalised,
                Coords::Fit,
                Coords::Pixels {
                    width: 1e-30,
                    height: 1e-30,
                },
            ] {
                render_face(N, N, &f, coords, &style).unwrap();
            }
        }
        // every point at the same far place
        let f = vec![[f32::MAX, f32::MAX]; 68];
        render_face(N, N, &f, Coords::Normalised, &style).unwrap();
        render_face(N, N, &f, Coords::Fit, &style).unwrap();
        // points spanning the whole f32 range
        let mut f = face.clone();
        f[0] = [f32::MIN, f32::MIN];
        f[1] = [f32::MAX, f32::MAX];
        render_face(N, N, &f, Coords::Fit, &style).unwrap();
    }
}

/// Fuzz finding (`cli_render`, fuzz/README.md): two neighbouring points far off the same side at very
/// different distances (the outer lip's 48 at y = -6.4e31, 49 at y = -9.6e12). The segment between them
/// misses the canvas, but in f64 `a.y - y0 == a.y`, so the clip returned `t0 = t1 = 1` and the far end
/// itself (-9.6e12) went to tiny-skia, whose stroke filler then panicked (`alpha_runs.rs`: unwrap on
/// `None` in a release build, `walk_edges`' assertion in a debug one).
#[test]
fn far_neighbours_on_one_side_never_reach_the_rasteriser() {
    let face = reference_face();
    for (near, far) in [
        (-9.574085e12f32, -6.368118e31f32),
        (-1e10, -1e30),
        (1e12, 3e33),
    ] {
        for (i, j) in [(48, 49), (49, 48), (0, 1), (36, 37)] {
            for axis in [0, 1] {
                let mut f = face.clone();
                f[i][axis] = far;
                f[j][axis] = near;
                for style in [
                    Style::default(),
                    Style::filled(),
                    Style::portrait(),
                    Style::debug(),
                ] {
                    for n in [96, 256] {
                        render_grid(n, n, &[&f], Some(1), Coords::Normalised, &style).unwrap();
                    }
                }
            }
        }
    }
}

#[test]
fn face_entirely_off_canvas_draws_nothing() {
    for style in [Style::filled(), Style::portrait()] {
        let f: Vec<[f32; 2]> = reference_face()
            .iter()
            .map(|p| [p[0] + 50.0, p[1] - 3.0])
            .collect();
        let p = render_face(N, N, &f, Coords::Normalised, &style).unwrap();
        assert_eq!(inked_pixels(&p, &style), 0);
    }
}

#[test]
fn portrait_proportions_are_checked() {
    use headmotion_render::Portrait;
    for (forehead, iris, brow) in [(-0.1, 0.2, 0.03), (0.5, f32::NAN, 0.03), (0.5, 0.2, 0.5)] {
        let style = Style {
            portrait: Some(Portrait {
                forehead,
                iris_size: iris,
                brow_width: brow,
                ..Portrait::default()
            }),
            ..Style::portrait()
        };
        let e = render_face(N, N, &reference_face(), Coords::Fit, &style).unwrap_err();
        assert!(e.to_string().contains("portrait."), "{e}");
    }
    assert!(Style::named("portrait").unwrap().portrait.is_some());
    let e = Style::named("cubist").unwrap_err();
    assert!(e.contains("portrait") && e.contains("lines"), "{e}");
}

#[test]
fn collapsed_faces_render() {
    let style = Style::debug();
    // one finite point, the rest NaN
    let mut f = [[f32::NAN; 2]; 68];
    f[30] = [3.0, 4.0];
    let p = render_face(N, N, &f, Coords::Fit, &style).unwrap();
    assert!(
        inked_pixels(&p, &style) > 0,
        "the marker of the single point is drawn"
    );
    // all points equal
    let f = [[0.5f32, 0.5]; 68];
    render_face(N, N, &f, Coords::Fit, &style).unwrap();
    render_face(N, N, &f, Coords::Normalised, &style).unwrap();
}

#[test]
fn canvas_sizes_are_checked_before_allocating() {
    let face = reference_face();
    let s = Style::default();
    for (w, h) in [(0, 10), (10, 0), (0, 0)] {
        let e = render_face(w, h, &face, Coords::Normalised, &s).unwrap_err();
        assert!(matches!(e, Error::EmptyCanvas { .. }), "{e}");
    }
    for (w, h) in [
        (MAX_SIDE + 1, 1),
        (1, u32::MAX),
        (u32::MAX, u32::MAX),
        (MAX_SIDE, MAX_SIDE),
    ] {
        let e = render_face(w, h, &face, Coords::Normalised, &s).unwrap_err();
        assert!(matches!(e, Error::CanvasTooLarge { .. }), "{w}x{h}: {e}");
    }
    // a long thin canvas within the limits is fine
    render_face(MAX_SIDE, 4, &face, Coords::Normalised, &s).unwrap();
    // a strip that would be too wide
    let frames = vec![face.as_slice(); 10_000];
    let e = render_strip(&frames, (96, 96), 1, Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::CanvasTooLarge { .. }), "{e}");
    let e = render_strip(&frames, (0, 96), 1, Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::EmptyCanvas { .. }), "{e}");
    let e = render_grid(0, 96, &[], None, Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::EmptyCanvas { .. }), "{e}");
}

#[test]
fn tiny_canvases_and_cells_work() {
    let face = reference_face();
    let s = Style::debug();
    render_face(1, 1, &face, Coords::Normalised, &s).unwrap();
    let crowd = vec![face.as_slice(); 64];
    render_grid(1, 1, &crowd, None, Coords::Normalised, &s).unwrap();
    render_grid(3, 200, &crowd, Some(64), Coords::Normalised, &s).unwrap();
    render_strip(&crowd, (1, 1), 7, Coords::Normalised, &s).unwrap();
}

#[test]
fn viewports_are_checked_and_may_lie_anywhere() {
    let face = reference_face();
    let s = Style::default();
    let mut p = new_canvas(N, N, s.background).unwrap();
    for vp in [
        Viewport::new(0.0, 0.0, 0.0, 10.0),
        Viewport::new(0.0, 0.0, 10.0, -5.0),
        Viewport::new(f32::NAN, 0.0, 10.0, 10.0),
        Viewport::new(0.0, 0.0, f32::INFINITY, 10.0),
    ] {
        let e = draw_face(&mut p.as_mut(), &face, Coords::Normalised, vp, &s).unwrap_err();
        assert!(matches!(e, Error::InvalidViewport { .. }), "{e}");
    }
    for vp in [
        Viewport::new(1e30, -1e30, 10.0, 10.0),
        Viewport::new(0.0, 0.0, 1e30, 1e30),
        Viewport::new(-1e6, -1e6, 2e6, 2e6),
        Viewport::new(0.0, 0.0, 1e-30, 1e-30),
    ] {
        draw_face(&mut p.as_mut(), &face, Coords::Normalised, vp, &s).unwrap();
    }
    let faces = [(face.as_slice(), Viewport::new(0.0, 0.0, -1.0, 1.0))];
    let e = render_scene(N, N, &faces, Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::Face { index: 0, .. }), "{e}");
}

#[test]
fn bad_coords_and_styles_are_errors() {
    let face = reference_face();
    for c in [
        Coords::Pixels {
            width: 0.0,
            height: 480.0,
        },
        Coords::Pixels {
            width: 640.0,
            height: f32::NAN,
        },
        Coords::Source {
            x: 0.0,
            y: 0.0,
            width: -1.0,
            height: 1.0,
        },
    ] {
        let e = render_face(N, N, &face, c, &Style::default()).unwrap_err();
        assert!(matches!(e, Error::InvalidCoords { .. }), "{e}");
    }
    for s in [
        Style::default().with_line_width(-1.0),
        Style::default().with_line_width(f32::NAN),
        Style::default().with_line_width(1e6),
        Style {
            markers: Some(f32::INFINITY),
            ..Style::default()
        },
        Style {
            markers: Some(-2.0),
            ..Style::default()
        },
    ] {
        let e = render_face(N, N, &face, Coords::Normalised, &s).unwrap_err();
        assert!(matches!(e, Error::InvalidStyle { .. }), "{e}");
    }
    // the extremes of the accepted range draw
    let fat = Style {
        markers: Some(256.0),
        ..Style::default().with_line_width(256.0)
    };
    render_face(N, N, &face, Coords::Normalised, &fat).unwrap();
    let none = Style {
        markers: Some(0.0),
        ..Style::default()
    };
    render_face(N, N, &face, Coords::Normalised, &none).unwrap();
}

#[test]
fn grid_and_strip_arguments_are_checked() {
    let face = reference_face();
    let s = Style::default();
    let e = render_grid(N, N, &[&face], Some(0), Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::InvalidGrid), "{e}");
    let empty = render_grid(N, N, &[], None, Coords::Normalised, &s).unwrap();
    assert_eq!(inked_pixels(&empty, &s), 0);
    let e = render_strip(&[&face], (N, N), 0, Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::InvalidStep), "{e}");
    let e = render_strip(&[], (N, N), 1, Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::NoFrames), "{e}");
    let strip = render_strip(&[&face, &face, &face], (N, 50), 2, Coords::Normalised, &s).unwrap();
    assert_eq!((strip.width(), strip.height()), (2 * N, 50));
}

#[test]
fn crowd_faces_are_clipped_to_their_cells() {
    let face = reference_face();
    let off: Vec<[f32; 2]> = face.iter().map(|p| [p[0] + 0.8, p[1]]).collect();
    let (s, cell) = (Style::default(), 64);
    let layout = CrowdLayout::new(2, true);
    let draw = |first: &[[f32; 2]]| {
        render_crowd(
            &layout,
            cell,
            &[first, &face],
            &[&face, &face],
            Coords::Normalised,
            &s,
        )
        .unwrap()
    };
    let (wanders, stays) = (draw(&off), draw(&face));
    assert_eq!((stays.width(), stays.height()), (4 * cell, cell));
    let cells = |p: &Pixmap, x0: u32| -> Vec<_> {
        (0..p.height())
            .flat_map(|y| (x0..p.width()).map(move |x| (x, y)))
            .map(|(x, y)| p.pixel(x, y))
            .collect()
    };
    assert_eq!(
        cells(&wanders, cell),
        cells(&stays, cell),
        "the partner's cell is untouched"
    );
    assert_ne!(cells(&wanders, 0), cells(&stays, 0));
    let e = render_crowd(&layout, 0, &[&face], &[], Coords::Normalised, &s).unwrap_err();
    assert!(matches!(e, Error::EmptyCanvas { .. }), "{e}");
}

#[test]
fn draws_into_a_borrowed_buffer() {
    let face = reference_face();
    let s = Style::default();
    let mut buf = vec![0u8; (N * N * 4) as usize];
    let mut pm = PixmapMut::from_bytes(&mut buf, N, N).unwrap();
    draw_face(&mut pm, &face, Coords::Normalised, Viewport::full(N, N), &s).unwrap();
    assert!(buf.iter().any(|&b| b != 0));
}

#[test]
fn error_messages_are_lower_case_and_name_a_fix() {
    let errors = [
        Error::WrongPointCount { got: 3 },
        Error::EmptyCanvas {
            width: 0,
            height: 1,
        },
        Error::CanvasTooLarge {
            width: 1,
            height: 1 << 20,
        },
        Error::InvalidViewport { rect: [0.0; 4] },
        Error::InvalidCoords { rect: [0.0; 4] },
        Error::InvalidStyle {
            field: "line_width",
            value: -1.0,
        },
        Error::InvalidGrid,
        Error::InvalidStep,
        Error::NoFrames,
        Error::FrameSizeMismatch {
            expected: (1, 1),
            got: (2, 2),
        },
        Error::GifTooLarge {
            width: 70000,
            height: 1,
        },
        Error::InvalidFps { fps: 0 },
        Error::InvalidPalette { len: 0 },
        Error::InvalidSpeed { speed: 0 },
    ];
    for e in errors {
        let m = e.to_string();
        assert!(m.chars().next().is_some_and(|c| c.is_lowercase()), "{m}");
        assert!(m.contains(": "), "no fix named: {m}");
    }
}
