//! `viewer`: opens the headmotion viewer window (`cargo run --release --bin viewer`).
//!
//! Options: `--root DIR` uses the models and faces of another checkout; `--help`.

use std::path::PathBuf;
use std::process::ExitCode;

use headmotion_viewer::ViewerApp;

fn main() -> ExitCode {
    let mut root: Option<PathBuf> = None;
    let mut args = std::env::args_os().skip(1);
    while let Some(a) = args.next() {
        match a.to_str() {
            Some("-h" | "--help") => {
                println!(
                    "usage: viewer [--root DIR]\n\n\
                     Opens the headmotion viewer on the default shipped model.\n\n\
                     options:\n  --root DIR   project folder holding assets/ (default: found from the current\n               dir, the executable or the source tree)\n  -h, --help   print this help"
                );
                return ExitCode::SUCCESS;
            }
            Some("--root") => match args.next() {
                Some(dir) => root = Some(PathBuf::from(dir)),
                None => {
                    eprintln!("error: --root needs a folder; see `viewer --help`");
                    return ExitCode::from(2);
                }
            },
            _ => {
                eprintln!("error: unknown argument {a:?}; see `viewer --help`");
                return ExitCode::from(2);
            }
        }
    }
    let app = match root {
        Some(r) if !r.is_dir() => {
            eprintln!("error: --root {} is not a folder", r.display());
            return ExitCode::from(2);
        }
        Some(r) => ViewerApp::new(Some(r)),
        None => ViewerApp::discover(),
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
