//! `viewer`: opens the headmotion viewer window (`cargo run --release --bin viewer`).
//!
//! Options: `--root DIR` uses the models and faces of another checkout; `--slow A`, `--activity A` and
//! `--characters N` set the starting slow-sway amplitude, activity amplitude and crowd size (the
//! sliders' values; for screenshots and demos); `--help`.

use std::path::PathBuf;
use std::process::ExitCode;

use headmotion_viewer::ViewerApp;

/// The value after `flag` as a number in `lo..=hi`, or a message naming the fix.
fn number(flag: &str, v: Option<std::ffi::OsString>, lo: f32, hi: f32) -> Result<f32, String> {
    let s =
        v.ok_or_else(|| format!("{flag} needs a number in [{lo}, {hi}]; see `viewer --help`"))?;
    match s.to_str().and_then(|t| t.parse::<f32>().ok()) {
        Some(x) if (lo..=hi).contains(&x) => Ok(x),
        _ => Err(format!(
            "{flag} {s:?}: give a number in [{lo}, {hi}]; see `viewer --help`"
        )),
    }
}

fn main() -> ExitCode {
    let mut root: Option<PathBuf> = None;
    let (mut slow, mut activity, mut characters) = (None, None, None);
    let mut args = std::env::args_os().skip(1);
    while let Some(a) = args.next() {
        match a.to_str() {
            Some("-h" | "--help") => {
                println!(
                    "usage: viewer [--root DIR] [--slow A] [--activity A] [--characters N]\n\n\
                     Opens the headmotion viewer on the default shipped model.\n\n\
                     options:\n  --root DIR       project folder holding assets/ (default: found from the current\n                   dir, the executable or the source tree)\n  --slow A         starting slow-sway amplitude, 0..4 (default 1; the slider)\n  --activity A     starting activity amplitude, 0..4 (default 1; the slider)\n  --characters N   starting crowd size, 1..64 (default 1)\n  -h, --help       print this help"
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
            Some(flag @ ("--slow" | "--activity" | "--characters")) => {
                let (lo, hi) = if flag == "--characters" {
                    (1.0, 64.0)
                } else {
                    (0.0, 4.0)
                };
                match number(flag, args.next(), lo, hi) {
                    Ok(x) if flag == "--slow" => slow = Some(x),
                    Ok(x) if flag == "--activity" => activity = Some(x),
                    Ok(x) => characters = Some(x.round() as usize),
                    Err(e) => {
                        eprintln!("error: {e}");
                        return ExitCode::from(2);
                    }
                }
            }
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
    let mut app = app;
    if slow.is_some() || activity.is_some() {
        let mut s = app.settings();
        s.slow = slow.unwrap_or(s.slow);
        s.activity = activity.unwrap_or(s.activity);
        app.set_settings(s);
    }
    if let Some(n) = characters {
        app.set_characters(n);
    }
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
