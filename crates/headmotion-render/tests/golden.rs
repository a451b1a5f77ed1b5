//! Golden images: small renders compared pixel for pixel with committed PNGs in
//! `tests/golden/`. Regenerate after an intended change with
//! `HEADMOTION_BLESS=1 cargo test -p headmotion-render --test golden` and look at the diff.

mod common;

use common::{moving_face, reference_face, test_path, transform};
use headmotion_render::tiny_skia::Pixmap;
use headmotion_render::{
    render_face, render_grid, render_scene, render_strip, save_png, to_rgba8, Coords, Style,
    Viewport,
};

fn check(name: &str, pixmap: &Pixmap) {
    let path = test_path(&format!("golden/{name}.png"));
    if std::env::var_os("HEADMOTION_BLESS").is_some_and(|v| v != "0") {
        save_png(pixmap.as_ref(), &path).expect("write golden");
        return;
    }
    let want = match image::open(&path) {
        Ok(img) => img.to_rgba8(),
        Err(e) => panic!(
            "{}: {e}: run `HEADMOTION_BLESS=1 cargo test -p headmotion-render --test golden` to create it",
            path.display()
        ),
    };
    let got = to_rgba8(pixmap.as_ref());
    assert_eq!(
        (want.width(), want.height()),
        (pixmap.width(), pixmap.height()),
        "{name}: golden size differs"
    );
    if want.as_raw() != &got {
        let diff = want
            .as_raw()
            .iter()
            .zip(&got)
            .filter(|(a, b)| a != b)
            .count();
        let max = want
            .as_raw()
            .iter()
            .zip(&got)
            .map(|(a, b)| a.abs_diff(*b))
            .max()
            .unwrap_or(0);
        let actual = std::env::temp_dir().join(format!("headmotion-render-{name}-actual.png"));
        let _ = save_png(pixmap.as_ref(), &actual);
        panic!(
            "{name}: {diff} channel values differ (max {max}); actual render saved to {}; \
             if the change is intended, rerun with HEADMOTION_BLESS=1",
            actual.display()
        );
    }
}

#[test]
fn default_style() {
    check(
        "default",
        &render_face(
            96,
            96,
            &reference_face(),
            Coords::Normalised,
            &Style::default(),
        )
        .unwrap(),
    );
}

#[test]
fn portrait_style_fit() {
    check(
        "portrait_fit",
        &render_face(128, 128, &reference_face(), Coords::Fit, &Style::portrait()).unwrap(),
    );
}

#[test]
fn portrait_blink_covers_the_irises() {
    // lids closed: the upper lid points onto the lower ones, so no iris or pupil can show
    let mut face = reference_face();
    for (up, down) in [(37, 41), (38, 40), (43, 47), (44, 46)] {
        face[up] = face[down];
    }
    check(
        "portrait_blink",
        &render_face(128, 128, &face, Coords::Fit, &Style::portrait()).unwrap(),
    );
}

#[test]
fn debug_style_fit() {
    check(
        "debug_fit",
        &render_face(96, 96, &reference_face(), Coords::Fit, &Style::debug()).unwrap(),
    );
}

#[test]
fn filled_style_fit() {
    check(
        "filled_fit",
        &render_face(96, 96, &reference_face(), Coords::Fit, &Style::filled()).unwrap(),
    );
}

#[test]
fn hairline_rotated() {
    let face = transform(&reference_face(), 0.4, 1.2, [0.0, 0.0]);
    let style = Style::default().with_line_width(0.0);
    check(
        "hairline_rotated",
        &render_face(96, 96, &face, Coords::Normalised, &style).unwrap(),
    );
}

/// A face in pixel coordinates of a 640x480 frame, letterboxed into a 96x96 canvas.
#[test]
fn pixels_letterboxed() {
    let face: Vec<[f32; 2]> = reference_face()
        .iter()
        .map(|p| [p[0] * 480.0 + 200.0, p[1] * 480.0])
        .collect();
    let img = render_face(
        96,
        96,
        &face,
        Coords::Pixels {
            width: 640.0,
            height: 480.0,
        },
        &Style::default(),
    );
    check("pixels_letterboxed", &img.unwrap());
}

#[test]
fn grid_of_four() {
    let base = reference_face();
    let faces: Vec<Vec<[f32; 2]>> = (0..4).map(|t| moving_face(&base, t * 3, 12)).collect();
    let refs: Vec<&[[f32; 2]]> = faces.iter().map(|f| f.as_slice()).collect();
    let style = Style::default().with_line_width(1.0);
    check(
        "grid4",
        &render_grid(96, 96, &refs, None, Coords::Normalised, &style).unwrap(),
    );
}

#[test]
fn overlapping_scene() {
    let face = reference_face();
    let faces = [
        (face.as_slice(), Viewport::new(-20.0, 0.0, 96.0, 96.0)),
        (face.as_slice(), Viewport::new(30.0, 20.0, 60.0, 60.0)),
    ];
    check(
        "scene",
        &render_scene(96, 64, &faces, Coords::Normalised, &Style::filled()).unwrap(),
    );
}

#[test]
fn strip_every_third() {
    let base = reference_face();
    let frames: Vec<Vec<[f32; 2]>> = (0..9).map(|t| moving_face(&base, t, 9)).collect();
    let refs: Vec<&[[f32; 2]]> = frames.iter().map(|f| f.as_slice()).collect();
    check(
        "strip",
        &render_strip(&refs, (48, 48), 3, Coords::Normalised, &Style::default()).unwrap(),
    );
}

/// Bad points: NaN (the chin and an eye corner), one point far away (the jaw start, its
/// segment runs to the left edge) and one infinite (a brow end).
#[test]
fn degenerate_points() {
    let mut face = reference_face();
    face[8] = [f32::NAN, f32::NAN];
    face[39] = [0.5, f32::NAN];
    face[0] = [-1e30, face[1][1]];
    face[26] = [f32::INFINITY, 0.3];
    check(
        "degenerate",
        &render_face(96, 96, &face, Coords::Normalised, &Style::filled()).unwrap(),
    );
}
