//! Renderer benchmark: `cargo bench -p headmotion-render --bench render`.
//!
//! Prints a table and writes `reports/bench/render.json` (workspace root): the median time of
//! one 256x256 face per style (clear + draw into a reused pixmap, the viewer's per-frame path,
//! and `render_face` with its allocation), a 512x512 grid of 64 faces, and the time to encode
//! 250 frames of 256x256 as GIF with each palette mode. `HEADMOTION_BENCH_QUICK=1` takes fewer
//! samples.

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use headmotion_render::tiny_skia::Pixmap;
use headmotion_render::{
    draw_face, new_canvas, render_face, render_grid, Coords, GifEncoder, GifOptions, GifPalette,
    Style, Viewport,
};

/// Median and minimum of `samples` timings (microseconds) of `f`, after a warm-up.
fn time_us(samples: usize, mut f: impl FnMut()) -> (f64, f64) {
    for _ in 0..samples.div_ceil(10).max(2) {
        f();
    }
    let mut t: Vec<f64> = (0..samples)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[t.len() / 2], t[0])
}

struct Row {
    name: String,
    median_us: f64,
    min_us: f64,
    note: String,
}

fn main() {
    let quick = std::env::var_os("HEADMOTION_BENCH_QUICK").is_some();
    let n = if quick { 200 } else { 2000 };
    let face = common::reference_face();
    let mut rows = Vec::new();

    let styles = [
        ("hairline (0 px)", Style::default().with_line_width(0.0)),
        ("1 px (default)", Style::default()),
        ("1.5 px round", Style::default().with_line_width(1.5)),
        ("2 px round", Style::default().with_line_width(2.0)),
        ("filled (2 px + fills)", Style::filled()),
        ("debug (hairline + dots)", Style::debug()),
    ];
    let mut pix = new_canvas(256, 256, Style::default().background).unwrap();
    for (name, style) in &styles {
        let (med, min) = time_us(n, || {
            pix.fill(style.background);
            draw_face(
                &mut pix.as_mut(),
                &face,
                Coords::Normalised,
                Viewport::full(256, 256),
                style,
            )
            .unwrap();
        });
        rows.push(Row {
            name: format!("face 256x256 {name}"),
            median_us: med,
            min_us: min,
            note: "clear + draw".into(),
        });
    }
    let style = Style::default();
    let (med, min) = time_us(n, || {
        std::hint::black_box(render_face(256, 256, &face, Coords::Normalised, &style).unwrap());
    });
    rows.push(Row {
        name: "render_face 256x256 default".into(),
        median_us: med,
        min_us: min,
        note: "allocate + clear + draw".into(),
    });

    let crowd: Vec<Vec<[f32; 2]>> = (0..64).map(|t| common::moving_face(&face, t, 64)).collect();
    let refs: Vec<&[[f32; 2]]> = crowd.iter().map(|f| f.as_slice()).collect();
    for (name, style) in [
        ("hairline", Style::default().with_line_width(0.0)),
        ("1 px", Style::default().with_line_width(1.0)),
    ] {
        let (med, min) = time_us(n / 20, || {
            std::hint::black_box(
                render_grid(512, 512, &refs, None, Coords::Normalised, &style).unwrap(),
            );
        });
        rows.push(Row {
            name: format!("grid 64 faces 512x512 {name}"),
            median_us: med,
            min_us: min,
            note: "8x8 cells of 64 px".into(),
        });
    }

    // GIF: 250 frames (10 s at 25 fps) of 256x256.
    let frames: Vec<Pixmap> = (0..250)
        .map(|t| {
            render_face(
                256,
                256,
                &common::moving_face(&face, t, 250),
                Coords::Normalised,
                &style,
            )
            .unwrap()
        })
        .collect();
    let modes = [
        ("fixed palette (for_style)", GifOptions::for_style(&style)),
        ("first-frame palette", GifOptions::default()),
        (
            "per-frame, speed 30",
            GifOptions {
                palette: GifPalette::PerFrame { speed: 30 },
                ..GifOptions::default()
            },
        ),
        (
            "per-frame, speed 10",
            GifOptions {
                palette: GifPalette::PerFrame { speed: 10 },
                ..GifOptions::default()
            },
        ),
    ];
    let reps = if quick { 1 } else { 3 };
    for (name, opts) in &modes {
        let mut bytes = 0;
        let (med, min) = time_us(reps, || {
            let mut enc = GifEncoder::new(Vec::with_capacity(1 << 22), opts).unwrap();
            for f in &frames {
                enc.push(f.as_ref()).unwrap();
            }
            bytes = enc.finish().unwrap().len();
        });
        rows.push(Row {
            name: format!("gif 250 frames 256x256 {name}"),
            median_us: med,
            min_us: min,
            note: format!("{} KiB, {:.2} ms/frame", bytes / 1024, med / 1e3 / 250.0),
        });
    }

    println!("{:<48} {:>14} {:>14}  note", "case", "median us", "min us");
    for r in &rows {
        println!(
            "{:<48} {:>14.1} {:>14.1}  {}",
            r.name, r.median_us, r.min_us, r.note
        );
    }

    let json_rows: Vec<String> = rows
        .iter()
        .map(|r| {
            format!(
                "    {{\"case\": {:?}, \"median_us\": {:.2}, \"min_us\": {:.2}, \"note\": {:?}}}",
                r.name, r.median_us, r.min_us, r.note
            )
        })
        .collect();
    let json = format!(
        "{{\n  \"bench\": \"headmotion-render\",\n  \"samples\": {n},\n  \"profile\": {:?},\n  \"results\": [\n{}\n  ]\n}}\n",
        if cfg!(debug_assertions) { "debug" } else { "release" },
        json_rows.join(",\n")
    );
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../reports/bench");
    match std::fs::create_dir_all(&dir).and_then(|_| std::fs::write(dir.join("render.json"), json))
    {
        Ok(()) => println!("wrote {}", dir.join("render.json").display()),
        Err(e) => eprintln!("cannot write {}: {e}", dir.display()),
    }
}
