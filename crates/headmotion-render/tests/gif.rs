//! GIF export: round trips through the `image` crate's decoder, timing, palettes, errors.

mod common;

use std::path::PathBuf;

use common::{moving_face, reference_face};
use headmotion_render::tiny_skia::Pixmap;
use headmotion_render::{
    new_canvas, render_face, to_rgba8, write_gif, write_gif_with, Coords, Error, GifEncoder,
    GifOptions, GifPalette, Palette, Style, DEFAULT_FPS,
};
use image::AnimationDecoder;

/// A file name in the temporary folder, unique to this test process.
fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!(
        "headmotion-render-test-{}-{name}",
        std::process::id()
    ))
}

fn frames(style: &Style, n: usize, size: u32) -> Vec<Pixmap> {
    let face = reference_face();
    (0..n)
        .map(|t| {
            render_face(
                size,
                size,
                &moving_face(&face, t, n),
                Coords::Normalised,
                style,
            )
            .unwrap()
        })
        .collect()
}

/// Decoded frames (RGBA8) and their delays in milliseconds.
fn decode(bytes: &[u8]) -> Vec<(image::RgbaImage, u32)> {
    let dec = image::codecs::gif::GifDecoder::new(std::io::Cursor::new(bytes)).unwrap();
    dec.into_frames()
        .map(|f| {
            let f = f.unwrap();
            let (num, den) = f.delay().numer_denom_ms();
            (f.into_buffer(), num / den)
        })
        .collect()
}

/// Largest and mean absolute channel error between a source frame and its decoded copy.
fn error(src: &Pixmap, dec: &image::RgbaImage) -> (u8, f64) {
    let a = to_rgba8(src.as_ref());
    let b = dec.as_raw();
    assert_eq!(a.len(), b.len());
    let mut max = 0u8;
    let mut sum = 0u64;
    for (x, y) in a.iter().zip(b) {
        let d = x.abs_diff(*y);
        max = max.max(d);
        sum += d as u64;
    }
    (max, sum as f64 / a.len() as f64)
}

#[test]
fn fixed_palette_round_trip_is_close() {
    // (style, largest channel error): where two inks overlap (debug: red dots on the lines)
    // the mix is on no ramp and maps to the nearest entry
    for (name, style, max_err) in [
        ("default", Style::default(), 48),
        ("debug", Style::debug(), 96),
        ("filled", Style::filled(), 48),
    ] {
        let src = frames(&style, 12, 64);
        let mut enc = GifEncoder::new(Vec::new(), &GifOptions::for_style(&style)).unwrap();
        for f in &src {
            enc.push(f.as_ref()).unwrap();
        }
        assert_eq!(enc.frames(), 12);
        let bytes = enc.finish().unwrap();
        let dec = decode(&bytes);
        assert_eq!(dec.len(), 12);
        for ((img, delay), s) in dec.iter().zip(&src) {
            assert_eq!(*delay, 40, "25 fps is 4 cs a frame");
            assert_eq!((img.width(), img.height()), (64, 64));
            let (max, mean) = error(s, img);
            // background and pure ink are exact, anti-aliased edges land on the ramps
            assert!(
                mean < 0.5 && max < max_err,
                "style {name}: max {max} mean {mean}"
            );
            // the background pixel (corner) is exact
            assert_eq!(
                img.get_pixel(0, 0).0,
                [
                    s.pixel(0, 0).unwrap().red(),
                    s.pixel(0, 0).unwrap().green(),
                    s.pixel(0, 0).unwrap().blue(),
                    255
                ]
            );
        }
    }
}

#[test]
fn first_frame_and_per_frame_palettes_round_trip() {
    let style = Style::default();
    let src = frames(&style, 6, 48);
    for palette in [GifPalette::FirstFrame, GifPalette::PerFrame { speed: 10 }] {
        let opts = GifOptions {
            palette: palette.clone(),
            fps: 10,
            ..GifOptions::default()
        };
        let path = tmp(&format!("{palette:?}.gif").replace([' ', '{', '}', ':'], ""));
        write_gif_with(&src, &path, &opts).unwrap();
        let dec = decode(&std::fs::read(&path).unwrap());
        let _ = std::fs::remove_file(&path);
        assert_eq!(dec.len(), 6);
        for ((img, delay), s) in dec.iter().zip(&src) {
            assert_eq!(*delay, 100);
            let (max, mean) = error(s, img);
            assert!(mean < 1.0 && max < 64, "{palette:?}: max {max} mean {mean}");
        }
    }
    // write_gif: the default (first-frame) palette at the given rate, from owned frames
    let path = tmp("owned.gif");
    write_gif(src.clone(), &path, DEFAULT_FPS).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(decode(&bytes).len(), 6);
}

/// Unchanged frames are written as 1x1 updates but still decode to full frames with delays.
#[test]
fn static_and_partly_changing_sequences_decode_whole() {
    let style = Style::default();
    let still = frames(&style, 1, 64).remove(0);
    let moving = frames(&style, 3, 64);
    let seq = [&still, &still, &moving[1], &moving[1], &still];
    let mut enc = GifEncoder::new(Vec::new(), &GifOptions::for_style(&style)).unwrap();
    for f in seq {
        enc.push(f.as_ref()).unwrap();
    }
    let bytes = enc.finish().unwrap();
    let dec = decode(&bytes);
    assert_eq!(dec.len(), 5);
    for ((img, delay), s) in dec.iter().zip(seq) {
        assert_eq!(*delay, 40);
        assert!(error(s, img).1 < 0.5);
    }
    assert_eq!(dec[0].0, dec[1].0);
    assert_eq!(dec[0].0, dec[4].0);
    assert_ne!(dec[0].0, dec[2].0);
}

#[test]
fn transparent_pixels_use_the_matte() {
    let mut p = Pixmap::new(8, 8).unwrap(); // fully transparent
    p.fill_rect(
        headmotion_render::tiny_skia::Rect::from_xywh(0.0, 0.0, 4.0, 8.0).unwrap(),
        &headmotion_render::tiny_skia::Paint::default(),
        headmotion_render::tiny_skia::Transform::identity(),
        None,
    );
    let opts = GifOptions {
        matte: [10, 200, 30],
        ..GifOptions::default()
    };
    let mut enc = GifEncoder::new(Vec::new(), &opts).unwrap();
    enc.push(p.as_ref()).unwrap();
    let dec = decode(&enc.finish().unwrap());
    assert_eq!(dec[0].0.get_pixel(7, 0).0, [10, 200, 30, 255]);
    assert_eq!(dec[0].0.get_pixel(0, 0).0, [0, 0, 0, 255]); // the default paint is opaque black
}

#[test]
fn frame_delays_follow_fps() {
    for (fps, cs) in [(25, 4), (30, 3), (50, 2), (100, 1), (1, 100), (7, 14)] {
        assert_eq!(
            GifOptions {
                fps,
                ..GifOptions::default()
            }
            .delay_cs()
            .unwrap(),
            cs,
            "fps {fps}"
        );
    }
    for fps in [0, 101, u32::MAX] {
        let o = GifOptions {
            fps,
            ..GifOptions::default()
        };
        assert!(matches!(o.delay_cs(), Err(Error::InvalidFps { .. })));
        assert!(matches!(
            GifEncoder::new(Vec::new(), &o),
            Err(Error::InvalidFps { .. })
        ));
    }
}

#[test]
fn encoder_errors() {
    let style = Style::default();
    // frames of different sizes
    let mut enc = GifEncoder::new(Vec::new(), &GifOptions::for_style(&style)).unwrap();
    enc.push(new_canvas(10, 10, style.background).unwrap().as_ref())
        .unwrap();
    let e = enc
        .push(new_canvas(10, 11, style.background).unwrap().as_ref())
        .unwrap_err();
    assert!(
        matches!(
            e,
            Error::FrameSizeMismatch {
                expected: (10, 10),
                got: (10, 11)
            }
        ),
        "{e}"
    );
    enc.finish().unwrap();
    // no frames
    let enc = GifEncoder::new(Vec::new(), &GifOptions::default()).unwrap();
    assert!(matches!(enc.finish(), Err(Error::NoFrames)));
    let path = tmp("never.gif");
    let _ = std::fs::remove_file(&path);
    assert!(matches!(
        write_gif(Vec::<Pixmap>::new(), &path, 25),
        Err(Error::NoFrames)
    ));
    assert!(!path.exists(), "nothing is created for no frames");
    // bad speed
    for speed in [0, 31, -5] {
        let o = GifOptions {
            palette: GifPalette::PerFrame { speed },
            ..GifOptions::default()
        };
        assert!(matches!(
            GifEncoder::new(Vec::new(), &o),
            Err(Error::InvalidSpeed { .. })
        ));
    }
    // a folder that does not exist
    let e = write_gif(frames(&style, 1, 8), "/nonexistent-dir/x.gif", 25).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent-dir/x.gif"), "{e}");
    // a frame too wide for gif (65536 x 1 fits the canvas limits)
    let wide = Pixmap::new(65536, 1).unwrap();
    let mut enc = GifEncoder::new(Vec::new(), &GifOptions::default()).unwrap();
    assert!(matches!(
        enc.push(wide.as_ref()),
        Err(Error::GifTooLarge { .. })
    ));
}

#[test]
fn palettes() {
    assert!(matches!(
        Palette::new(&[]),
        Err(Error::InvalidPalette { len: 0 })
    ));
    assert!(matches!(
        Palette::new(&[[0; 3]; 257]),
        Err(Error::InvalidPalette { len: 257 })
    ));
    let p = Palette::new(&[[0, 0, 0], [255, 255, 255], [250, 0, 0]]).unwrap();
    assert_eq!(p.nearest([10, 10, 10]), 0);
    assert_eq!(p.nearest([200, 200, 200]), 1);
    assert_eq!(p.nearest([200, 20, 0]), 2);
    for style in [Style::default(), Style::debug(), Style::filled()] {
        let p = Palette::from_style(&style);
        assert!(
            p.colors().len() <= 256 && p.colors().len() > 100,
            "{}",
            p.colors().len()
        );
        let bg = style.background.to_color_u8();
        assert_eq!(p.colors()[0], [bg.red(), bg.green(), bg.blue()]);
        let jaw = style.jaw.to_color_u8();
        assert!(p.colors().contains(&[jaw.red(), jaw.green(), jaw.blue()]));
    }
    // a style whose inks all equal the background has a one-colour palette
    let c = Style::default().background;
    let flat = Style {
        jaw: c,
        brows: c,
        nose: c,
        eyes: c,
        lips: c,
        ..Style::default()
    };
    assert_eq!(Palette::from_style(&flat).colors().len(), 1);
}
