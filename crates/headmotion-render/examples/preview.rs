//! Renders the reference face in every preset style, a crowd, a strip and a 50-frame GIF
//! into a folder, to look at: `cargo run -p headmotion-render --example preview -- /tmp/render`.

#[path = "../tests/common/mod.rs"]
mod common;

use headmotion_render::{
    render_face, render_grid, render_strip, save_png, write_gif_with, Coords, GifOptions, Style,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "/tmp/headmotion-render".into()),
    );
    std::fs::create_dir_all(&dir)?;
    let face = common::reference_face();
    let styles = [
        ("default", Style::default()),
        ("debug", Style::debug()),
        ("filled", Style::filled()),
        ("hairline", Style::default().with_line_width(0.0)),
        ("w1", Style::default().with_line_width(1.0)),
        ("w2", Style::default().with_line_width(2.0)),
    ];
    for (name, style) in &styles {
        for size in [96u32, 256] {
            let img = render_face(size, size, &face, Coords::Normalised, style)?;
            save_png(img.as_ref(), dir.join(format!("{name}_{size}.png")))?;
        }
        let fit = render_face(256, 256, &face, Coords::Fit, style)?;
        save_png(fit.as_ref(), dir.join(format!("{name}_fit.png")))?;
    }
    let frames: Vec<Vec<[f32; 2]>> = (0..50).map(|t| common::moving_face(&face, t, 50)).collect();
    let refs: Vec<&[[f32; 2]]> = frames.iter().map(|f| f.as_slice()).collect();
    let style = Style::default();
    let grid = render_grid(
        512,
        512,
        &refs[..16],
        None,
        Coords::Normalised,
        &style.clone().with_line_width(1.0),
    )?;
    save_png(grid.as_ref(), dir.join("grid.png"))?;
    let strip = render_strip(&refs, (96, 96), 5, Coords::Normalised, &style)?;
    save_png(strip.as_ref(), dir.join("strip.png"))?;
    for (name, style) in [("default", Style::default()), ("filled", Style::filled())] {
        let pix = refs
            .iter()
            .map(|f| render_face(256, 256, f, Coords::Normalised, &style))
            .collect::<Result<Vec<_>, _>>()?;
        write_gif_with(
            &pix,
            dir.join(format!("moving_{name}.gif")),
            &GifOptions::for_style(&style),
        )?;
    }
    println!("wrote previews into {}", dir.display());
    Ok(())
}
