//! Drawing faces into tiny-skia pixmaps: one face ([`draw_face`], [`render_face`]), crowds
//! ([`render_grid`], [`render_scene`], [`render_crowd`]) and strips of frames ([`render_strip`]).
//!
//! Per face: the optional filled [`Portrait`] (skin, eyes with irises, thick brows, lips), optional
//! fills (outer lips, inner mouth, eyes), then one anti-aliased stroke per
//! [`Part`] (all regions of a part in one path, so 5 stroke calls), then optional dots.
//! Landmarks that are not finite break their polylines (the segments touching them are skipped,
//! the rest is drawn); segments are clipped to the canvas grown by the ink's reach, so points far
//! off the canvas draw the visible part of their segments and nothing else.

use tiny_skia::{
    Color, FillRule, LineCap, LineJoin, Paint, PathBuilder, Pixmap, PixmapMut, PixmapPaint, Stroke,
    Transform,
};

use crate::clip::{clip_polygon, clip_segment, lerp, Rect};
use crate::layout::{CrowdLayout, Grid};
use crate::mapping::{Coords, Mapping, Viewport};
use crate::regions::{
    regions, Part, Region, INNER_LIPS_REGION, LANDMARKS, LEFT_EYE_REGION, OUTER_LIPS_REGION,
    RIGHT_EYE_REGION,
};
use crate::style::Portrait;
use crate::{Error, Style};

/// Largest canvas side in pixels.
pub const MAX_SIDE: u32 = 16384;
/// Largest canvas area in pixels (2^26, a 256 MiB pixmap).
pub const MAX_PIXELS: u64 = 1 << 26;

fn check_size(width: u64, height: u64) -> Result<(), Error> {
    if width == 0 || height == 0 {
        Err(Error::EmptyCanvas { width, height })
    } else if width > MAX_SIDE as u64 || height > MAX_SIDE as u64 || width * height > MAX_PIXELS {
        Err(Error::CanvasTooLarge { width, height })
    } else {
        Ok(())
    }
}

/// A `width` x `height` pixmap filled with `background`.
///
/// # Errors
/// [`Error::EmptyCanvas`] for a zero side; [`Error::CanvasTooLarge`] above [`MAX_SIDE`] a side
/// or [`MAX_PIXELS`] in all.
pub fn new_canvas(width: u32, height: u32, background: Color) -> Result<Pixmap, Error> {
    check_size(width as u64, height as u64)?;
    let mut p = Pixmap::new(width, height).ok_or(Error::CanvasTooLarge {
        width: width as u64,
        height: height as u64,
    })?;
    p.fill(background);
    Ok(p)
}

/// Draws one face of 68 landmarks into `viewport` of `pixmap` (which is not cleared first;
/// `style.background` is not painted, except inside the mouth when `fill_lips` is set).
///
/// Call it on an owned [`Pixmap`] with `draw_face(&mut pixmap.as_mut(), ...)`.
///
/// Points that are NaN or infinite break their polylines (touching segments are skipped, and
/// a loop with such a point is not filled); points far off the canvas are clipped, never
/// rejected. With [`Coords::Fit`] and no finite point, nothing is drawn.
///
/// # Errors
/// [`Error::WrongPointCount`] unless `points.len() == 68`; [`Error::InvalidStyle`],
/// [`Error::InvalidViewport`], [`Error::InvalidCoords`] for bad settings. Nothing is drawn on
/// error.
pub fn draw_face(
    pixmap: &mut PixmapMut<'_>,
    points: &[[f32; 2]],
    coords: Coords,
    viewport: Viewport,
    style: &Style,
) -> Result<(), Error> {
    if points.len() != LANDMARKS {
        return Err(Error::WrongPointCount { got: points.len() });
    }
    style.validate()?;
    let Some(map) = Mapping::new(coords, viewport, points)? else {
        return Ok(());
    };
    let mut mapped = [None; LANDMARKS];
    for (m, &p) in mapped.iter_mut().zip(points) {
        *m = map.map(p);
    }
    let reach = style.reach() as f64;
    let guard = Rect {
        x0: -reach,
        y0: -reach,
        x1: pixmap.width() as f64 + reach,
        y1: pixmap.height() as f64 + reach,
    };
    let mut paint = Paint {
        anti_alias: true,
        ..Paint::default()
    };

    if let Some(portrait) = &style.portrait {
        draw_portrait(pixmap, &mapped, &guard, portrait, &mut paint);
    }
    if style.fill_lips {
        fill_loop(
            pixmap,
            &mapped,
            &OUTER_LIPS_REGION,
            &guard,
            style.lips,
            &mut paint,
        );
        fill_loop(
            pixmap,
            &mapped,
            &INNER_LIPS_REGION,
            &guard,
            style.background,
            &mut paint,
        );
    }
    if style.fill_eyes {
        fill_loop(
            pixmap,
            &mapped,
            &RIGHT_EYE_REGION,
            &guard,
            style.eyes,
            &mut paint,
        );
        fill_loop(
            pixmap,
            &mapped,
            &LEFT_EYE_REGION,
            &guard,
            style.eyes,
            &mut paint,
        );
    }

    let width = style.line_width;
    let round = width > 0.0;
    let stroke = Stroke {
        width,
        line_cap: if round { LineCap::Round } else { LineCap::Butt },
        line_join: if round {
            LineJoin::Round
        } else {
            LineJoin::Miter
        },
        ..Stroke::default()
    };
    let all = regions(style.join_nose);
    for part in Part::ALL {
        let mut pb = PathBuilder::new();
        for r in all.iter().filter(|r| r.part == part) {
            add_polyline(&mut pb, &mapped, r, &guard);
        }
        if let Some(path) = pb.finish() {
            paint.set_color(style.color(part));
            pixmap.stroke_path(&path, &paint, &stroke, Transform::identity(), None);
        }
    }

    if let Some(radius) = style.markers.filter(|&r| r > 0.0) {
        let mut pb = PathBuilder::new();
        for p in mapped.iter().flatten() {
            if guard.contains(*p) {
                pb.push_circle(p[0] as f32, p[1] as f32, radius);
            }
        }
        if let Some(path) = pb.finish() {
            paint.set_color(style.marker_color);
            pixmap.fill_path(
                &path,
                &paint,
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }
    Ok(())
}

/// The landmarks of `region`, mapped (at most 17 points: the jaw).
fn gather(
    mapped: &[Option<[f64; 2]>; LANDMARKS],
    region: &Region,
) -> ([Option<[f64; 2]>; 17], usize) {
    let mut pts = [None; 17];
    let n = region.indices.len().min(17);
    for (p, &i) in pts.iter_mut().zip(&region.indices[..n]) {
        *p = mapped[i];
    }
    (pts, n)
}

/// Appends `region` to `pb` as sub-paths: one closed or open sub-path when every point is
/// finite and inside `guard`, else the clipped visible pieces.
fn add_polyline(
    pb: &mut PathBuilder,
    mapped: &[Option<[f64; 2]>; LANDMARKS],
    region: &Region,
    guard: &Rect,
) {
    let (pts, n) = gather(mapped, region);
    if n < 2 {
        return;
    }
    let pts = &pts[..n];
    if pts.iter().all(|p| p.is_some_and(|p| guard.contains(p))) {
        for (k, p) in pts.iter().flatten().enumerate() {
            if k == 0 {
                pb.move_to(p[0] as f32, p[1] as f32);
            } else {
                pb.line_to(p[0] as f32, p[1] as f32);
            }
        }
        if region.closed {
            pb.close();
        }
        return;
    }
    let segments = if region.closed { n } else { n - 1 };
    // End of the sub-path being built, when it ends at an unclipped landmark.
    let mut pen: Option<[f64; 2]> = None;
    for s in 0..segments {
        let (Some(a), Some(b)) = (pts[s], pts[(s + 1) % n]) else {
            pen = None;
            continue;
        };
        let Some((t0, t1)) = clip_segment(a, b, guard) else {
            pen = None;
            continue;
        };
        // clamped: the clip's rounding can leave an end (even an unclipped one, t = 1) far outside
        let ca = guard.clamp(if t0 > 0.0 { lerp(a, b, t0) } else { a });
        let cb = guard.clamp(if t1 < 1.0 { lerp(a, b, t1) } else { b });
        if t0 > 0.0 || pen != Some(a) {
            pb.move_to(ca[0] as f32, ca[1] as f32);
        }
        pb.line_to(cb[0] as f32, cb[1] as f32);
        pen = if t1 >= 1.0 { Some(b) } else { None };
    }
}

/// Fills the closed loop `region` with `color` (even-odd), clipped to `guard`; skipped when a
/// point is not finite.
fn fill_loop(
    pixmap: &mut PixmapMut<'_>,
    mapped: &[Option<[f64; 2]>; LANDMARKS],
    region: &Region,
    guard: &Rect,
    color: Color,
    paint: &mut Paint<'_>,
) {
    let (pts, n) = gather(mapped, region);
    let mut poly = [[0.0f64; 2]; 17];
    for (q, p) in poly.iter_mut().zip(&pts[..n]) {
        match p {
            Some(p) => *q = *p,
            None => return,
        }
    }
    fill_poly(pixmap, &poly[..n], guard, color, paint);
}

/// Fills the polygon `poly` (even-odd) with `color`, clipped to `guard`, through `mask` if given.
fn fill_poly(
    pixmap: &mut PixmapMut<'_>,
    poly: &[[f64; 2]],
    guard: &Rect,
    color: Color,
    paint: &mut Paint<'_>,
) {
    let mut clipped = Vec::new();
    let pts: &[[f64; 2]] = if poly.iter().all(|p| guard.contains(*p)) {
        poly
    } else {
        clip_polygon(poly, guard, &mut clipped);
        &clipped
    };
    if pts.len() < 3 {
        return;
    }
    let mut pb = PathBuilder::new();
    for (k, p) in pts.iter().enumerate() {
        if k == 0 {
            pb.move_to(p[0] as f32, p[1] as f32);
        } else {
            pb.line_to(p[0] as f32, p[1] as f32);
        }
    }
    pb.close();
    if let Some(path) = pb.finish() {
        paint.set_color(color);
        pixmap.fill_path(&path, paint, FillRule::EvenOdd, Transform::identity(), None);
    }
}

/// Sutherland-Hodgman: `subject` clipped to the convex polygon `clip` (either winding; an eye loop
/// is convex up to landmark noise, where the result is a close approximation).
fn clip_to_convex(subject: &[[f64; 2]], clip: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let n = clip.len();
    // the winding of `clip`: positive area = counter-clockwise in these (y-down) coordinates
    let area: f64 = (0..n)
        .map(|i| {
            let (a, b) = (clip[i], clip[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    let sign = if area >= 0.0 { 1.0 } else { -1.0 };
    let mut out = subject.to_vec();
    for i in 0..n {
        let (a, b) = (clip[i], clip[(i + 1) % n]);
        let side =
            |p: [f64; 2]| sign * ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]));
        let input = std::mem::take(&mut out);
        let m = input.len();
        for j in 0..m {
            let (p, q) = (input[j], input[(j + 1) % m]);
            let (sp, sq) = (side(p), side(q));
            if sp >= 0.0 {
                out.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
        if out.len() < 3 {
            return Vec::new();
        }
    }
    out
}

/// Every landmark of `idx`, or `None` when one is not finite.
fn pick<const N: usize>(
    mapped: &[Option<[f64; 2]>; LANDMARKS],
    idx: [usize; N],
) -> Option<[[f64; 2]; N]> {
    let mut out = [[0.0; 2]; N];
    for (o, i) in out.iter_mut().zip(idx) {
        *o = mapped[i]?;
    }
    Some(out)
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The filled face of [`Portrait`] (see its documentation for the construction), drawn under the
/// outlines. Skipped when the landmarks it needs are not finite or the face is degenerate.
fn draw_portrait(
    pixmap: &mut PixmapMut<'_>,
    mapped: &[Option<[f64; 2]>; LANDMARKS],
    guard: &Rect,
    p: &Portrait,
    paint: &mut Paint<'_>,
) {
    let Some(all) = pick(mapped, std::array::from_fn::<usize, LANDMARKS, _>(|i| i)) else {
        return;
    };
    let (chin, bridge) = (all[8], all[27]);
    let axis = dist(chin, bridge);
    let width = dist(all[0], all[16]);
    if !(axis > 1e-6 && width > 1e-6) || axis > 1e6 || width > 1e6 {
        return;
    }
    // skin: the jaw, closed by a half-ellipse dome from jaw end 16 back to 0 over the forehead: its
    // axis is the line 0-16, its height the highest brow point above that line plus `forehead` / 2
    // chin-to-bridge lengths, tilted with the face's own up direction (chin to nose bridge)
    let up = [(bridge[0] - chin[0]) / axis, (bridge[1] - chin[1]) / axis];
    let (l, r) = (all[0], all[16]);
    let c = [(l[0] + r[0]) / 2.0, (l[1] + r[1]) / 2.0];
    let half = [(r[0] - l[0]) / 2.0, (r[1] - l[1]) / 2.0];
    let brow_top = all[17..27]
        .iter()
        .map(|q| (q[0] - c[0]) * up[0] + (q[1] - c[1]) * up[1])
        .fold(0.0f64, f64::max);
    let dome = brow_top + 0.5 * p.forehead as f64 * axis;
    let mut skin: Vec<[f64; 2]> = all[0..17].to_vec();
    for k in 1..24 {
        let t = k as f64 * std::f64::consts::PI / 24.0; // 16 -> 0 through the top
        let (ct, st) = (t.cos(), t.sin());
        skin.push([
            c[0] + half[0] * ct + up[0] * dome * st,
            c[1] + half[1] * ct + up[1] * dome * st,
        ]);
    }
    fill_poly(pixmap, &skin, guard, p.skin, paint);

    // eyes: white, then the iris and pupil clipped to the eye loop (a closing lid covers them)
    for eye in [36..42, 42..48] {
        let loop_pts: Vec<[f64; 2]> = all[eye].to_vec();
        fill_poly(pixmap, &loop_pts, guard, p.eye_white, paint);
        let n = loop_pts.len() as f64;
        let c = loop_pts
            .iter()
            .fold([0.0, 0.0], |a, q| [a[0] + q[0] / n, a[1] + q[1] / n]);
        let r = p.iris_size as f64 * dist(loop_pts[0], loop_pts[3]);
        for (radius, color) in [(r, p.iris), (r * 0.45, p.pupil)] {
            if radius < 0.2 {
                continue;
            }
            let circle: Vec<[f64; 2]> = (0..32)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::TAU / 32.0;
                    [c[0] + radius * a.cos(), c[1] + radius * a.sin()]
                })
                .collect();
            let inside = clip_to_convex(&circle, &loop_pts);
            fill_poly(pixmap, &inside, guard, color, paint);
        }
    }

    // brows: thick round strokes
    let bw = (p.brow_width as f64 * width) as f32;
    if bw > 0.0 {
        let mut pb = PathBuilder::new();
        for brow in [17..22, 22..27] {
            if !all[brow.clone()].iter().all(|q| guard.contains(*q)) {
                continue;
            }
            for (k, q) in all[brow].iter().enumerate() {
                if k == 0 {
                    pb.move_to(q[0] as f32, q[1] as f32);
                } else {
                    pb.line_to(q[0] as f32, q[1] as f32);
                }
            }
        }
        if let Some(path) = pb.finish() {
            let stroke = Stroke {
                width: bw,
                line_cap: LineCap::Round,
                line_join: LineJoin::Round,
                ..Stroke::default()
            };
            paint.set_color(p.brows);
            pixmap.stroke_path(&path, paint, &stroke, Transform::identity(), None);
        }
    }

    // lips and the open mouth
    fill_poly(pixmap, &all[48..60], guard, p.lips, paint);
    fill_poly(pixmap, &all[60..68], guard, p.mouth, paint);
}

/// One face on a new `width` x `height` canvas of `style.background`.
///
/// # Errors
/// As [`new_canvas`] and [`draw_face`].
pub fn render_face(
    width: u32,
    height: u32,
    points: &[[f32; 2]],
    coords: Coords,
    style: &Style,
) -> Result<Pixmap, Error> {
    let mut p = new_canvas(width, height, style.background)?;
    draw_face(
        &mut p.as_mut(),
        points,
        coords,
        Viewport::full(width, height),
        style,
    )?;
    Ok(p)
}

/// A crowd: `faces` laid out row by row in a grid of equal cells on a `width` x `height`
/// canvas. `cols` defaults to `ceil(sqrt(n))` ([`Grid::square`]); rows are `ceil(n / cols)`. Each face is mapped
/// into its cell with `coords`. No faces give an empty canvas of the background colour.
///
/// # Errors
/// As [`new_canvas`]; [`Error::InvalidGrid`] for `cols == Some(0)`; a face's error from
/// [`draw_face`] wrapped in [`Error::Face`] with its index.
pub fn render_grid(
    width: u32,
    height: u32,
    faces: &[&[[f32; 2]]],
    cols: Option<u32>,
    coords: Coords,
    style: &Style,
) -> Result<Pixmap, Error> {
    let grid = match cols {
        Some(0) => return Err(Error::InvalidGrid),
        Some(c) => Grid::with_cols(faces.len(), c as usize),
        None => Grid::square(faces.len()),
    };
    let mut p = new_canvas(width, height, style.background)?;
    let cw = width as f32 / grid.cols as f32;
    let ch = height as f32 / grid.rows as f32;
    for (i, face) in faces.iter().enumerate() {
        let (c, r) = grid.cell(i);
        let vp = Viewport::new(c as f32 * cw, r as f32 * ch, cw, ch);
        draw_face(&mut p.as_mut(), face, coords, vp, style).map_err(|e| e.in_face(i))?;
    }
    Ok(p)
}

/// A crowd at explicit places: every face is drawn into its own viewport (which may overlap
/// others or leave the canvas), in order, on a `width` x `height` canvas.
///
/// # Errors
/// As [`new_canvas`]; a face's error from [`draw_face`] wrapped in [`Error::Face`].
pub fn render_scene(
    width: u32,
    height: u32,
    faces: &[(&[[f32; 2]], Viewport)],
    coords: Coords,
    style: &Style,
) -> Result<Pixmap, Error> {
    let mut p = new_canvas(width, height, style.background)?;
    for (i, (face, vp)) in faces.iter().enumerate() {
        draw_face(&mut p.as_mut(), face, coords, *vp, style).map_err(|e| e.in_face(i))?;
    }
    Ok(p)
}

/// A crowd on screen ([`CrowdLayout`]): `characters[i]` drawn into its [`CrowdLayout::cell`] and, with partners, `partners[i]` (when
/// given) beside it in [`Style::dimmed`], on a canvas of [`CrowdLayout::canvas_size`] in
/// `style.background`. Lines thin in small cells ([`Style::for_cell`]). Each face is drawn into a
/// cell-sized tile that is then copied in, so a face that wanders off (an untrained model) is
/// clipped to its cell and never paints over, or slows down, the rest of the crowd.
///
/// # Errors
/// As [`new_canvas`] (a zero `cell`: [`Error::EmptyCanvas`]); a face's error from [`draw_face`]
/// wrapped in [`Error::Face`] with its character's index.
pub fn render_crowd(
    layout: &CrowdLayout,
    cell: u32,
    characters: &[&[[f32; 2]]],
    partners: &[&[[f32; 2]]],
    coords: Coords,
    style: &Style,
) -> Result<Pixmap, Error> {
    let [width, height] = layout.canvas_size(cell);
    let style = style.for_cell(cell);
    let partner_style = style.dimmed();
    let mut canvas = new_canvas(width, height, style.background)?;
    let mut tile = new_canvas(cell, cell, style.background)?;
    let paint = PixmapPaint::default();
    let mut put = |(col, row): (usize, usize), face: &[[f32; 2]], st: &Style| {
        tile.fill(st.background);
        draw_face(
            &mut tile.as_mut(),
            face,
            coords,
            Viewport::full(cell, cell),
            st,
        )?;
        let (x, y) = ((col as u32 * cell) as i32, (row as u32 * cell) as i32);
        canvas.draw_pixmap(x, y, tile.as_ref(), &paint, Transform::identity(), None);
        Ok::<(), Error>(())
    };
    for (i, face) in characters.iter().enumerate() {
        let (c, r) = layout.cell(i);
        put((c, r), face, &style).map_err(|e| e.in_face(i))?;
        if let Some(partner) = partners.get(i).filter(|_| layout.partners) {
            put((c + 1, r), partner, &partner_style).map_err(|e| e.in_face(i))?;
        }
    }
    Ok(canvas)
}

/// Frames `0, every, 2 every, ...` side by side in one row, each in a `frame_size`
/// (width, height) cell: a contact sheet of a sequence. Use a fixed `coords`
/// ([`Coords::Normalised`], [`Coords::Pixels`] or [`Coords::fit_frames`]) to keep the motion
/// visible; [`Coords::Fit`] re-fits every frame.
///
/// # Errors
/// [`Error::NoFrames`] for no frames; [`Error::InvalidStep`] for `every == 0`;
/// [`Error::EmptyCanvas`] / [`Error::CanvasTooLarge`] for the cell or the whole strip; a
/// frame's error from [`draw_face`] wrapped in [`Error::Face`] with its index in `frames`.
pub fn render_strip(
    frames: &[&[[f32; 2]]],
    frame_size: (u32, u32),
    every: usize,
    coords: Coords,
    style: &Style,
) -> Result<Pixmap, Error> {
    if frames.is_empty() {
        return Err(Error::NoFrames);
    }
    if every == 0 {
        return Err(Error::InvalidStep);
    }
    let (fw, fh) = frame_size;
    check_size(fw as u64, fh as u64)?;
    let n = frames.len().div_ceil(every) as u64;
    let total = n.saturating_mul(fw as u64);
    check_size(total, fh as u64)?;
    let mut p = new_canvas(total as u32, fh, style.background)?;
    for (k, (i, face)) in frames.iter().enumerate().step_by(every).enumerate() {
        let vp = Viewport::new(k as f32 * fw as f32, 0.0, fw as f32, fh as f32);
        draw_face(&mut p.as_mut(), face, coords, vp, style).map_err(|e| e.in_face(i))?;
    }
    Ok(p)
}
