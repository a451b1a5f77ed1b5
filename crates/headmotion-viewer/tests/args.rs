//! The viewer's command line: what clap accepts and refuses, and the start-up each argument asks for
//! (model, face, sliders), with errors that name the fix instead of a panic.

use std::path::{Path, PathBuf};

use clap::{CommandFactory, Parser};
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use headmotion_viewer::args::{Args, Error};
use headmotion_viewer::ViewerApp;

/// The repository root (holds `assets/`).
fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("..")
}

fn parse(args: &[&str]) -> Result<Args, clap::Error> {
    Args::try_parse_from(std::iter::once("viewer").chain(args.iter().copied()))
}

/// The viewer on the repository's assets with `more` arguments.
fn open(more: &[&str]) -> Result<ViewerApp, Error> {
    let root = repo_root().display().to_string();
    let mut args = vec!["--assets", root.as_str()];
    args.extend_from_slice(more);
    parse(&args).unwrap().open()
}

#[test]
fn the_arguments_parse_like_the_clis() {
    Args::command().debug_assert();
    let a = parse(&[]).unwrap();
    assert_eq!(
        (a.assets, a.model, a.face, a.slow, a.activity, a.characters),
        (None, None, None, None, None, None)
    );
    let a = parse(&[
        "--assets",
        "some/dir",
        "--model",
        "suhmo-transformer",
        "--face",
        "face2.json",
        "--slow",
        "2",
        "--activity",
        "0",
        "--characters",
        "16",
    ])
    .unwrap();
    assert_eq!(a.assets, Some(PathBuf::from("some/dir")));
    assert_eq!(a.model.as_deref(), Some("suhmo-transformer"));
    assert_eq!(a.face.as_deref(), Some("face2.json"));
    assert_eq!(
        (a.slow, a.activity, a.characters),
        (Some(2.0), Some(0.0), Some(16))
    );
    // the old flag still works
    assert_eq!(
        parse(&["--root", "old/dir"]).unwrap().assets,
        Some(PathBuf::from("old/dir"))
    );
}

#[test]
fn bad_values_are_refused_with_the_range() {
    for (args, says) in [
        (&["--slow", "5"][..], "0 to 4"),
        (&["--activity", "-1"][..], "0 to 4"),
        (&["--slow", "loud"][..], "0 to 4"),
        (&["--characters", "0"][..], "1 to 256"),
        (&["--characters", "300"][..], "1 to 256"),
        (&["--characters", "2.5"][..], "1 to 256"),
        (&["--model"][..], "NAME|PATH"),
        (&["--frobnicate"][..], "--frobnicate"),
    ] {
        let e = parse(args).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{args:?}");
        let msg = e.to_string();
        assert!(msg.contains(says), "{args:?}: {msg}");
    }
}

#[test]
fn help_shows_the_options_and_an_example_but_not_the_old_name() {
    let help = Args::command().render_long_help().to_string();
    for s in [
        "--assets",
        "--model",
        "--face",
        "--slow",
        "--activity",
        "--characters",
        "Examples:",
    ] {
        assert!(help.contains(s), "no {s} in the help:\n{help}");
    }
    assert!(help.contains("viewer --model suhmo-transformer"), "{help}");
    assert!(!help.contains("--root"), "the alias is hidden:\n{help}");
}

#[test]
fn model_face_and_sliders_are_set_at_start() {
    let app = open(&[
        "--model",
        "suhmo-transformer",
        "--face",
        "face2",
        "--slow",
        "2",
        "--activity",
        "0.5",
        "--characters",
        "3",
    ])
    .unwrap();
    assert_eq!(app.model_name(), Some("suhmo-transformer"));
    assert_eq!(app.face_name(), "face2");
    assert_eq!((app.settings().slow, app.settings().activity), (2.0, 0.5));
    assert_eq!(app.characters(), 3);
    assert!(app.error().is_none(), "{:?}", app.error());
    // `mean` names the mean face, and a face file is used as it is
    assert!(open(&["--face", "mean"])
        .unwrap()
        .face_name()
        .contains("mean"));
    let file = repo_root().join("assets/faces/face3.json");
    let app = open(&["--face", file.to_str().unwrap()]).unwrap();
    assert_eq!(app.face_name(), "face3");
}

#[test]
fn unknown_names_list_what_exists_and_bad_files_name_the_fix() {
    let e = open(&["--model", "suhmo-gru"]).map(|_| ()).unwrap_err();
    assert!(matches!(e, Error::UnknownModel { .. }) && e.exit_code() == 2);
    let msg = e.to_string();
    assert!(
        msg.contains("suhmo-rnn") && msg.contains(".safetensors"),
        "{msg}"
    );

    let e = open(&["--face", "nobody"]).map(|_| ()).unwrap_err();
    assert!(matches!(e, Error::UnknownFace { .. }) && e.exit_code() == 2);
    assert!(e.to_string().contains("face1"), "{e}");

    let e = open(&["--model", "/no/such/model.safetensors"])
        .map(|_| ())
        .unwrap_err();
    assert!(matches!(e, Error::Model(_)) && e.exit_code() == 1, "{e:?}");
    assert!(e.to_string().contains("/no/such/model.safetensors"), "{e}");
    assert!(e.to_string().contains("--model"), "{e}");

    let bad = std::env::temp_dir().join(format!("hm-viewer-args-{}.json", std::process::id()));
    std::fs::write(&bad, "{\"points\": [[0, 0]]}").unwrap();
    let e = open(&["--face", bad.to_str().unwrap()])
        .map(|_| ())
        .unwrap_err();
    let _ = std::fs::remove_file(&bad);
    assert!(matches!(e, Error::Face(_)) && e.exit_code() == 1, "{e:?}");
    assert!(e.to_string().contains("--face"), "{e}");

    let e = parse(&["--assets", "/no/such/folder"])
        .unwrap()
        .open()
        .map(|_| ())
        .unwrap_err();
    assert!(matches!(e, Error::Assets(_)) && e.exit_code() == 2, "{e:?}");
    assert!(e.to_string().contains("/no/such/folder"), "{e}");
}

#[test]
fn the_window_opens_on_what_the_arguments_chose() {
    let app = open(&["--model", "suhmo-transformer", "--characters", "4"]).unwrap();
    let mut h = Harness::builder()
        .with_size(egui::vec2(1100.0, 900.0))
        .with_step_dt(1.0 / 25.0)
        .build_ui_state(|ui, app: &mut ViewerApp| app.ui(ui), app);
    h.run_steps(3);
    assert!(h.state().frame_index() > 0, "it plays");
    assert_eq!(h.state().characters(), 4);
    assert!(
        h.query_all_by_label_contains("suhmo-transformer")
            .next()
            .is_some(),
        "the picker shows the model"
    );
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
}
