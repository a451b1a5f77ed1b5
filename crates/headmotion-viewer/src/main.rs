//! `viewer`: opens the headmotion viewer window (`cargo run --release --bin viewer`).
//!
//! The arguments ([`headmotion_viewer::args::Args`], clap) match the `headmotion` CLI's: `--assets DIR`
//! (`--root` is an old, hidden alias), `--model NAME|PATH`, `--face NAME|PATH`, and `--slow A`,
//! `--activity A`, `--characters N` for the sliders' starting values; `--help` lists them with
//! examples. Exit codes: 0 ok, 1 a model or face failed to load or no window could open, 2 bad
//! arguments.

use std::process::ExitCode;

use clap::Parser;
use headmotion_viewer::args::Args;

fn main() -> ExitCode {
    let args = Args::parse(); // bad arguments: clap's message and exit code 2
    let app = match args.open() {
        Ok(app) => app,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(e.exit_code());
        }
    };
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1100.0, 760.0])
            .with_title("headmotion viewer"),
        ..Default::default()
    };
    match eframe::run_native(
        "headmotion viewer",
        options,
        Box::new(|_cc| Ok(Box::new(app))),
    ) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: cannot open the window ({e}); a display (X11 or Wayland) is needed, e.g. run under Xvfb");
            ExitCode::from(1)
        }
    }
}
