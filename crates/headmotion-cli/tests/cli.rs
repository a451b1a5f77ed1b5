//! Runs the real `headmotion` binary: outputs, exit codes and error messages.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use headmotion_cli::faces::MEAN_FACE;
use headmotion_cli::npy;

mod common;
use common::{repo_root, run, s, stderr, tmp};

/// A landmark npz in the shared data format: `landmarks` (T, 68, 2) float32 plus `detected`.
fn write_npz(path: &Path, frames: &[Option<[[f32; 2]; 68]>]) {
    let mut data = Vec::new();
    for f in frames {
        match f {
            Some(p) => data.extend(p.iter().flatten()),
            None => data.extend(std::iter::repeat_n(f32::NAN, 136)),
        }
    }
    let mut lm = Vec::new();
    npy::write_f32(&mut lm, &[frames.len(), 68, 2], &data).unwrap();
    let mut det = Vec::new();
    let flags: Vec<f32> = frames
        .iter()
        .map(|f| if f.is_some() { 1.0 } else { -1.0 })
        .collect();
    npy::write_f32(&mut det, &[frames.len()], &flags).unwrap();
    let file = std::fs::File::create(path).unwrap();
    let mut zip = zip::ZipWriter::new(file);
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    zip.start_file("landmarks.npy", opts).unwrap();
    zip.write_all(&lm).unwrap();
    zip.start_file("detected.npy", opts).unwrap();
    zip.write_all(&det).unwrap();
    zip.finish().unwrap();
}

fn read_npy(path: &Path) -> npy::NpyArray {
    npy::parse(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn help_and_usage_errors() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    for cmd in ["generate", "info", "list", "bench"] {
        assert!(out.contains(cmd), "{out}");
    }
    for cmd in ["generate", "info", "list", "render", "bench", "completions"] {
        for flag in ["--help", "-h"] {
            let o = run(&[cmd, flag]);
            assert!(o.status.success(), "{cmd} {flag}");
            let text = String::from_utf8_lossy(&o.stdout);
            assert!(text.contains(&format!("Usage: headmotion {cmd}")), "{cmd}");
            // issue 31: 1-3 example command lines after the options
            let examples = text.split("Examples:\n").nth(1).unwrap_or_default();
            let lines = examples
                .lines()
                .filter(|l| l.trim_start().starts_with("headmotion "))
                .count();
            assert!((1..=3).contains(&lines), "{cmd} {flag}: {text}");
            assert!(examples.contains(cmd), "{cmd} {flag}: {text}");
        }
    }
    // the default face is named: `mean`
    let o = run(&["generate", "--help"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("(default: `mean`)") && !text.contains("first shipped"),
        "{text}"
    );
    assert_eq!(run(&[]).status.code(), Some(2));
    let o = run(&["dance"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("unrecognized subcommand 'dance'"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn generate_npy_in_face_coordinates_and_deterministic() {
    let dir = tmp("npy");
    let a = dir.join("a.npy");
    let o = run(&["generate", "--seed", "3", "--frames", "30", "--out", s(&a)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let arr = read_npy(&a);
    assert_eq!(arr.shape, vec![30, 68, 2]);
    assert!(arr.data.iter().all(|v| v.is_finite()));

    let b = dir.join("b.npy");
    assert!(
        run(&["generate", "--seed", "3", "--frames", "30", "--out", s(&b)])
            .status
            .success()
    );
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "same seed, same frames"
    );
    let c = dir.join("c.npy");
    assert!(
        run(&["generate", "--seed", "4", "--frames", "30", "--out", s(&c)])
            .status
            .success()
    );
    assert_ne!(
        read_npy(&a).data,
        read_npy(&c).data,
        "another seed, other frames"
    );

    // a face in pixels gives frames in pixels
    let face = dir.join("pixels.json");
    let px: Vec<[f32; 2]> = MEAN_FACE
        .iter()
        .map(|p| [p[0] * 1000.0 + 50.0, p[1] * 1000.0 + 20.0])
        .collect();
    std::fs::write(&face, serde_json::to_string(&px).unwrap()).unwrap();
    let d = dir.join("d.npy");
    let o = run(&[
        "generate",
        "--face",
        s(&face),
        "--frames",
        "5",
        "--characters",
        "3",
        "--out",
        s(&d),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let arr = read_npy(&d);
    assert_eq!(arr.shape, vec![3, 5, 68, 2]);
    let nose_x = arr.data[30 * 2];
    assert!(
        (250.0..850.0).contains(&nose_x),
        "nose x {nose_x} is in the face's pixel frame"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn generate_with_a_smaller_kv_cache_stays_close_to_f32() {
    // issue 20: --kv f16 / i8 hold the Transformer's KV cache smaller; frames move by the rounding only
    let dir = tmp("kv");
    let mut got = Vec::new();
    for kv in ["f32", "f16", "i8"] {
        let p = dir.join(format!("{kv}.npy"));
        let o = run(&[
            "generate",
            "--model",
            "suhmo-transformer",
            "--frames",
            "40",
            "--kv",
            kv,
            "--out",
            s(&p),
        ]);
        assert!(o.status.success(), "{kv}: {}", stderr(&o));
        got.push(read_npy(&p).data);
    }
    for (kv, g) in ["f16", "i8"].iter().zip(&got[1..]) {
        let worst = got[0]
            .iter()
            .zip(g)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // the shipped faces are in pixels (about 200 px across): well under a pixel over 40 frames
        assert!(worst > 0.0 && worst < 1.0, "{kv}: {worst} px");
    }
    // an RNN has no KV cache: the same frames
    let (a, b) = (dir.join("rnn32.npy"), dir.join("rnn8.npy"));
    for (kv, p) in [("f32", &a), ("i8", &b)] {
        let o = run(&[
            "generate",
            "--model",
            "suhmo-rnn",
            "--frames",
            "20",
            "--kv",
            kv,
            "--out",
            s(p),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn generate_every_format() {
    let dir = tmp("formats");
    for (ext, magic) in [
        ("json", &b"{"[..]),
        ("csv", &b"character,frame,x0,y0"[..]),
        ("png", &b"\x89PNG"[..]),
        ("gif", &b"GIF89a"[..]),
    ] {
        let out = dir.join(format!("o.{ext}"));
        let o = run(&[
            "generate",
            "--frames",
            "12",
            "--characters",
            "2",
            "--face",
            "mean",
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "{ext}: {}", stderr(&o));
        let bytes = std::fs::read(&out).unwrap();
        assert!(bytes.starts_with(magic), "{ext}");
        if ext == "json" {
            let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            assert_eq!(v["frames"], 12);
            assert_eq!(v["streams"].as_array().unwrap().len(), 2);
            assert_eq!(v["streams"][1][11].as_array().unwrap().len(), 68);
        }
        if ext == "csv" {
            assert_eq!(String::from_utf8_lossy(&bytes).lines().count(), 1 + 24);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn npz_faces_use_the_first_frame_with_a_face() {
    let dir = tmp("npz");
    let npz = dir.join("clip.npz");
    let big: [[f32; 2]; 68] = MEAN_FACE.map(|p| [p[0] * 300.0, p[1] * 300.0]);
    write_npz(&npz, &[None, Some(big), Some(MEAN_FACE)]);
    let out = dir.join("o.npy");
    let o = run(&[
        "generate",
        "--face",
        s(&npz),
        "--frames",
        "3",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        read_npy(&out).data[60] > 10.0,
        "frame 1 (pixels x300) was used"
    );
    let o = run(&[
        "generate",
        "--face",
        s(&npz),
        "--face-frame",
        "2",
        "--frames",
        "3",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        read_npy(&out).data[60] < 1.5,
        "frame 2 (normalised) was used"
    );
    let o = run(&[
        "generate",
        "--face",
        s(&npz),
        "--face-frame",
        "0",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("no face was found in that frame"),
        "{}",
        stderr(&o)
    );
    let o = run(&[
        "generate",
        "--face",
        s(&npz),
        "--face-frame",
        "9",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("has 3 frames"), "{}", stderr(&o));
    let empty = dir.join("empty.npz");
    write_npz(&empty, &[None, None]);
    let o = run(&["generate", "--face", s(&empty), "--out", s(&out)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("no frame has all 68 landmarks"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The first `.npz` below `dir` (sorted, at most `depth` folders down).
fn find_npz(dir: &Path, depth: usize) -> Option<PathBuf> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    entries
        .iter()
        .find(|p| p.is_file() && p.extension().is_some_and(|x| x == "npz"))
        .cloned()
        .or_else(|| {
            (depth > 0)
                .then(|| {
                    entries
                        .iter()
                        .filter(|p| p.is_dir())
                        .find_map(|d| find_npz(d, depth - 1))
                })
                .flatten()
        })
}

#[test]
fn shared_data_npz_when_present() {
    let data = repo_root()
        .join("..")
        .join("shared")
        .join("data")
        .join("landmarks");
    let Some(clip) = find_npz(&data, 4) else {
        eprintln!("skipped: no ../shared/data/landmarks");
        return;
    };
    let dir = tmp("shared");
    let out = dir.join("o.npy");
    let o = run(&[
        "generate",
        "--face",
        s(&clip),
        "--frames",
        "10",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}: {}", clip.display(), stderr(&o));
    let arr = read_npy(&out);
    assert_eq!(arr.shape, vec![10, 68, 2]);
    assert!(
        arr.data.iter().any(|v| *v > 2.0),
        "pixel coordinates of the clip"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_arguments_exit_2() {
    let dir = tmp("args");
    let out = dir.join("o.npy");
    let o = s(&out);
    for (args, needle) in [
        (
            vec!["generate", "--frames", "0", "--out", o],
            "0 is not in 1..=1000000",
        ),
        (
            vec!["generate", "--frames", "abc", "--out", o],
            "invalid value 'abc' for '--frames <N>'",
        ),
        (vec!["generate", "--frames", "-3", "--out", o], "--frames"),
        (
            vec!["generate", "--out", "x.mp4"],
            "unsupported file extension",
        ),
        (
            vec!["generate", "--kv", "i4", "--out", o],
            "invalid value 'i4' for '--kv <KV>'",
        ),
        (
            vec!["generate", "--flip-prob", "2", "--out", o],
            "--flip-prob",
        ),
        (
            vec!["generate", "--init-vel", "nan", "--out", o],
            "--init-vel",
        ),
        (
            vec!["generate", "--characters", "1000", "--out", o],
            "--characters",
        ),
        (vec!["generate", "--frames", "10"], "--out <PATH>"),
        (
            vec!["generate", "--bogus", "1", "--out", o],
            "unexpected argument '--bogus'",
        ),
        (
            vec!["generate", "--out"],
            "a value is required for '--out <PATH>'",
        ),
        (
            vec!["generate", "--seed", "1", "--seed", "2", "--out", o],
            "'--seed <S>' cannot be used multiple times",
        ),
        (
            vec!["generate", "stray", "--out", o],
            "unexpected argument 'stray'",
        ),
        (vec!["generate", "--slow", "4.5", "--out", o], "--slow"),
        (
            vec!["generate", "--mode-origin", "1.5", "--out", o],
            "--mode-origin",
        ),
        (vec!["bench", "--presets", "gpu"], "--presets"),
        (vec!["bench", "--characters", "0"], "--characters"),
        (vec!["info", "a", "b"], "unexpected argument 'b'"),
        (vec!["completions", "tcsh"], "invalid value 'tcsh'"),
    ] {
        let r = run(&args);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {}", stderr(&r));
        assert!(stderr(&r).contains(needle), "{args:?}: {}", stderr(&r));
    }
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_files_exit_1() {
    let dir = tmp("files");
    let out = dir.join("o.npy");
    let garbage = dir.join("garbage.json");
    std::fs::write(&garbage, "[[1, 2], [3").unwrap();
    let short = dir.join("short.json");
    std::fs::write(&short, "[[1, 2], [3, 4]]").unwrap();
    let fake_npz = dir.join("fake.npz");
    std::fs::write(&fake_npz, "not a zip").unwrap();
    let fake_model = dir.join("m.safetensors");
    std::fs::write(&fake_model, [7u8; 100]).unwrap();
    for (args, needle) in [
        (
            vec!["generate", "--face", "/no/such/face.json", "--out", s(&out)],
            "cannot access",
        ),
        (
            vec!["generate", "--face", s(&garbage), "--out", s(&out)],
            "not valid json",
        ),
        (
            vec!["generate", "--face", s(&short), "--out", s(&out)],
            "expected 68",
        ),
        (
            vec!["generate", "--face", s(&fake_npz), "--out", s(&out)],
            "not a valid .npz",
        ),
        (
            vec!["generate", "--face", "nobody", "--out", s(&out)],
            "no face file or shipped face named `nobody`",
        ),
        (
            vec!["generate", "--model", s(&fake_model), "--out", s(&out)],
            "cannot load model",
        ),
        (
            vec!["generate", "--model", "no-such-model", "--out", s(&out)],
            "no model file or shipped model",
        ),
        (
            vec!["generate", "--out", "/no/such/dir/o.npy"],
            "cannot write /no/such/dir/o.npy",
        ),
        (vec!["info", s(&fake_model)], "cannot load model"),
        (
            vec!["--assets", "/no/such/assets", "list"],
            "--assets /no/such/assets",
        ),
    ] {
        let r = run(&args);
        assert_eq!(r.status.code(), Some(1), "{args:?}: {}", stderr(&r));
        assert!(stderr(&r).contains(needle), "{args:?}: {}", stderr(&r));
        assert!(!stderr(&r).contains("panicked"), "{args:?}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn info_list_and_model_bench() {
    let o = run(&["info"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    for key in [
        "file:",
        "kind:",
        "sizes:",
        "parameters",
        "state:",
        "latent:",
        "dtype:",
    ] {
        assert!(text.contains(key), "{text}");
    }
    let o = run(&["list"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("(default)") && text.contains("faces:") && text.contains("mean"),
        "{text}"
    );
    let o = run(&["bench", "--model", "mean-is-not-a-model"]);
    assert_eq!(o.status.code(), Some(1));
    let default_model = text
        .lines()
        .find(|l| l.contains("(default)"))
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_string();
    let o = run(&[
        "bench",
        "--model",
        &default_model,
        "--characters",
        "1,2",
        "--seconds",
        "0.02",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("fit in 40 ms"));
}

#[test]
fn asset_lookup_honours_assets_flag_and_env_and_skips_foreign_assets_folders() {
    // issue 17: a game project's own assets/ folder (no models/) must not be taken for ours
    let game = tmp("game");
    std::fs::create_dir_all(game.join("assets/textures")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_headmotion"))
        .arg("list")
        .current_dir(&game)
        .env_remove("HEADMOTION_ASSETS")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(!text.contains(s(&game)), "took the game's assets/: {text}");
    assert!(text.contains("(default)"), "{text}");
    // an explicit asset folder: only its models are listed, by flag or by environment variable
    let mine = game.join("hm-assets");
    std::fs::create_dir_all(mine.join("models")).unwrap();
    std::fs::copy(
        repo_root().join("tests/fixtures/rnn-gan.safetensors"),
        mine.join("models/my-model.safetensors"),
    )
    .unwrap();
    for (flag, env) in [(true, None), (false, Some(s(&mine)))] {
        let mut c = Command::new(env!("CARGO_BIN_EXE_headmotion"));
        if flag {
            c.args(["--assets", s(&mine)]);
        }
        c.arg("list")
            .current_dir(&game)
            .env_remove("HEADMOTION_ASSETS");
        if let Some(e) = env {
            c.env("HEADMOTION_ASSETS", e);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let models: Vec<&str> = text
            .lines()
            .filter(|l| l.contains(".safetensors"))
            .collect();
        assert_eq!(models.len(), 1, "{text}");
        assert!(models[0].contains("my-model"), "{text}");
    }
    // a wrong HEADMOTION_ASSETS is an error naming it (exit 1), not silently replaced
    let o = Command::new(env!("CARGO_BIN_EXE_headmotion"))
        .arg("list")
        .env("HEADMOTION_ASSETS", game.join("assets/textures"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("HEADMOTION_ASSETS"), "{}", stderr(&o));
    std::fs::remove_dir_all(&game).unwrap();
}

#[test]
fn completions_are_printed_for_bash() {
    let o = run(&["completions", "bash"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("headmotion") && text.contains("--frames"),
        "{text}"
    );
}

/// Version-2 semantic weights: `info` names the state, K and the bound knees; `generate` runs and
/// reports how often the bound engaged (the parity fixture is random-init, so it is busy).
#[test]
fn semantic_models_info_and_generate_report_the_bound() {
    let model = "tests/fixtures/rnn-semantic.safetensors";
    let o = run(&["info", model]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("state:       semantic, K = 24 modes, D = 28"),
        "{text}"
    );
    let o = run(&["info", model, "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["state"]["modes"], 24);
    assert_eq!(v["state"]["bounds"]["lo"].as_array().unwrap().len(), 28);
    let o = run(&["info", "tests/fixtures/rnn-gan.safetensors"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("state:       landmarks"));
    let out = tmp("semantic").join("s.npy");
    let o = run(&[
        "generate",
        "--model",
        model,
        "--frames",
        "20",
        "--characters",
        "2",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("bound engaged on"), "{}", stderr(&o));
    assert!(out.is_file());
}

/// A model with a slow sway layer (SPEC 9.8): `info` describes it, `--slow` sets its amplitude (0 = off).
#[test]
fn slow_layer_info_and_amplitude() {
    let model = "tests/fixtures/rnn-semantic-slow.safetensors";
    let o = run(&["info", model]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("slow layer:  VAR order P = 2, on the first S = 12 state coordinates, one knot every 3 frames")
            && text.contains("gain 1.5"),
        "{text}"
    );
    let o = run(&["info", "tests/fixtures/rnn-semantic.safetensors"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("slow layer:  none"));
    let help = run(&["generate", "--help"]);
    assert!(
        String::from_utf8_lossy(&help.stdout).contains("slow sway layer (0 = off, 1 = as trained"),
        "{}",
        String::from_utf8_lossy(&help.stdout)
    );
    let dir = tmp("slow");
    let gen = |a: &str| {
        let out = dir.join(format!("slow-{a}.npy"));
        let o = run(&[
            "generate",
            "--model",
            model,
            "--frames",
            "30",
            "--slow",
            a,
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "--slow {a}: {}", stderr(&o));
        std::fs::read(&out).unwrap()
    };
    let (off, on, loud) = (gen("0"), gen("1"), gen("2"));
    assert_ne!(off, on, "the layer moves the face");
    assert_ne!(on, loud);
    assert_eq!(on, gen("1"), "seeded: the same bytes again");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A model with an activity envelope (SPEC 9.9): `info` prints its three config keys (`none` without
/// one), `--activity` sets its amplitude (0 = the frames of the model without it), models without one
/// ignore it.
#[test]
fn activity_envelope_info_and_amplitude() {
    let model = "tests/fixtures/rnn-semantic-activity.safetensors";
    let o = run(&["info", model]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("activity:    between 0.5 within 0.7 tau 0.3 s"),
        "{text}"
    );
    let o = run(&["info", "tests/fixtures/rnn-semantic.safetensors"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("activity:    none"));
    let help = run(&["generate", "--help"]);
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(
        text.contains("Amplitude of the activity envelope, SPEC 9.9: 1 as shipped, 0 off"),
        "{text}"
    );
    let dir = tmp("activity");
    let gen = |model: &str, a: &str| {
        let out = dir.join(format!("act-{}-{a}.npy", model.len()));
        let o = run(&[
            "generate",
            "--model",
            model,
            "--frames",
            "30",
            "--activity",
            a,
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "--activity {a}: {}", stderr(&o));
        std::fs::read(&out).unwrap()
    };
    let (off, on, loud) = (gen(model, "0"), gen(model, "1"), gen(model, "2"));
    assert_ne!(off, on, "the envelope changes the motion");
    assert_ne!(on, loud);
    assert_eq!(on, gen(model, "1"), "seeded: the same bytes again");
    let plain = "tests/fixtures/rnn-semantic.safetensors";
    assert_eq!(
        gen(plain, "0"),
        gen(plain, "3"),
        "models without one ignore it"
    );
    let o = run(&[
        "generate",
        "--model",
        model,
        "--frames",
        "5",
        "--activity",
        "5",
        "--out",
        s(&dir.join("x.npy")),
    ]);
    assert!(!o.status.success(), "--activity 5 is out of range");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--mode-origin` (SPEC 9.5, issue 27 item 5): absent is the model's own (its config key; 0 for a file
/// without it), 0.5 moves a semantic face, a landmark model ignores it; `info` prints the model's own.
#[test]
fn mode_origin_flag() {
    let help = run(&["generate", "--help"]);
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(
        text.contains("Read the expression modes from this share of the face's own")
            && text.contains("Absent = the model's own mode origin"),
        "{text}"
    );
    let dir = tmp("mode-origin");
    let gen = |model: &str, m: Option<&str>| {
        let out = dir.join(format!("{}-{m:?}.npy", model.len()));
        let mut args = vec!["generate", "--model", model, "--frames", "30"];
        if let Some(m) = m {
            args.extend(["--mode-origin", m]);
        }
        args.extend(["--out", s(&out)]);
        let o = run(&args);
        assert!(o.status.success(), "--mode-origin {m:?}: {}", stderr(&o));
        std::fs::read(&out).unwrap()
    };
    let sem = "tests/fixtures/rnn-semantic.safetensors";
    let today = gen(sem, None);
    assert_eq!(today, gen(sem, Some("0")), "0 is today");
    assert_ne!(today, gen(sem, Some("0.5")), "0.5 moves the face");
    let lm = "tests/fixtures/rnn-gan.safetensors";
    assert_eq!(
        gen(lm, None),
        gen(lm, Some("1")),
        "landmark models ignore it"
    );
    // a model trained with m = 0.5 (config key `mode_origin`) runs with it unless the flag overrides it
    let keyed = "tests/fixtures/rnn-semantic-origin.safetensors";
    let own = gen(keyed, None);
    assert_eq!(own, gen(keyed, Some("0.5")), "absent = the model's 0.5");
    assert_ne!(own, gen(keyed, Some("0")), "0 overrides it");
    std::fs::remove_dir_all(&dir).unwrap();
    for (model, line) in [
        (keyed, "mode origin: 0.5 "),
        (sem, "mode origin: 0 "),
        (lm, "mode origin: none (landmark model)"),
    ] {
        let o = run(&["info", model]);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.contains(line), "{model}: no `{line}` in\n{text}");
    }
}

#[test]
fn bench_names_the_kernel_path_and_refuses_one_the_cpu_lacks() {
    let fixture = repo_root().join("tests/fixtures/rnn-gan.safetensors");
    let base = [
        "bench",
        "--model",
        s(&fixture),
        "--characters",
        "1",
        "--seconds",
        "0.01",
    ];
    // the process default from the environment, and --kernels, both reach every kernel
    let o = Command::new(env!("CARGO_BIN_EXE_headmotion"))
        .args(base)
        .current_dir(repo_root())
        .env("HEADMOTION_KERNELS", "portable")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("portable kernels on"),
        "{:?}",
        o
    );
    for path in headmotion::KernelPath::supported() {
        let o = run(&[&base[..], &["--kernels", path.as_str()]].concat());
        assert!(o.status.success(), "{path}: {}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(out.contains(&format!("{path} kernels on")), "{path}: {out}");
    }
    for path in headmotion::KernelPath::CONCRETE {
        if path.is_supported() {
            continue;
        }
        let o = run(&[&base[..], &["--kernels", path.as_str()]].concat());
        assert_eq!(o.status.code(), Some(2), "{path}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("this CPU cannot run") && e.contains("portable"),
            "{e}"
        );
    }
}

/// Issue 31: `info` is a short summary with the licence line of a trained model; `info --json` is
/// everything, as valid JSON on stdout.
#[test]
fn info_is_short_and_info_json_has_everything() {
    let o = run(&["info", "suhmo-rnn"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(text.len() < 1500, "{} bytes:\n{text}", text.len());
    assert!(!text.contains("train:") && !text.contains('{'), "{text}");
    assert!(
        text.contains(
            "licence:     weights trained on third-party research footage: research and non-commercial use only"
        ),
        "{text}"
    );
    for key in [
        "slow layer:",
        "mode origin:",
        "activity:",
        "latent:      8 channels",
    ] {
        assert!(text.contains(key), "{key}: {text}");
    }
    let o = run(&["info", "suhmo-rnn", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(o.stderr.is_empty(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("valid JSON");
    assert_eq!(v["kind"], "suhmo-rnn");
    assert!(v["train"].is_object(), "the training provenance, parsed");
    assert!(v["config"]["hidden"].is_u64());
    assert!(v["licence"].as_str().unwrap().contains("non-commercial"));
    assert!(v["parameters"].as_u64().unwrap() > 0);
    // a random-init test fixture states no licence
    let o = run(&["info", "tests/fixtures/rnn-gan.safetensors"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        !text.contains("licence:") && text.contains("not trained"),
        "{text}"
    );
    let o = run(&["info", "tests/fixtures/rnn-gan.safetensors", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["licence"].is_null() && v["slow_layer"].is_null(), "{v}");
    assert_eq!(v["state"]["kind"], "landmarks");
}

/// Issue 31: an error prints its path once and names the fix (no "cannot write X: cannot write X").
#[test]
fn output_errors_name_the_path_once() {
    let dir = tmp("errors-once");
    let frames = dir.join("f.npy");
    let o = run(&["generate", "--frames", "3", "--out", s(&frames)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let missing = dir.join("missing");
    for ext in ["npy", "json", "csv", "png", "gif"] {
        let out = missing.join(format!("o.{ext}"));
        for args in [
            vec!["generate", "--frames", "3", "--out", s(&out)],
            vec!["render", "--input", s(&frames), "--out", s(&out)],
        ] {
            if args[0] == "render" && !matches!(ext, "png" | "gif") {
                continue;
            }
            let o = run(&args);
            assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
            let e = stderr(&o);
            assert_eq!(e.matches(s(&out)).count(), 1, "{args:?}: {e}");
            assert_eq!(e.matches("cannot write").count(), 1, "{args:?}: {e}");
            assert_eq!(e.lines().count(), 1, "{args:?}: {e}");
            assert!(
                e.contains(&format!("create the folder {} first", missing.display())),
                "{args:?}: {e}"
            );
        }
    }
    assert!(!missing.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 31: a missing model points at the shipped models, not at the training code.
#[test]
fn model_messages_point_at_the_shipped_models_not_python() {
    let dir = tmp("shipped-msg");
    let o = run(&["info", "/no/such/model.safetensors"]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert_eq!(e.matches("/no/such/model.safetensors").count(), 1, "{e}");
    assert!(e.contains("assets/models/") && !e.contains("python"), "{e}");
    // an asset folder without models
    std::fs::create_dir_all(dir.join("models")).unwrap();
    std::fs::create_dir_all(dir.join("faces")).unwrap();
    let o = run(&["--assets", s(&dir), "info"]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("--model PATH") && !e.contains("python") && !e.contains("train"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 31: `render --input` (the old `--frames` still works, hidden from the help).
#[test]
fn render_takes_input_and_still_the_old_frames_flag() {
    let dir = tmp("render-input");
    let frames = dir.join("f.npy");
    let o = run(&[
        "generate",
        "--frames",
        "6",
        "--characters",
        "2",
        "--out",
        s(&frames),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for (flag, out) in [("--input", "a.png"), ("--frames", "b.gif")] {
        let out = dir.join(out);
        let o = run(&["render", flag, s(&frames), "--out", s(&out)]);
        assert!(o.status.success(), "{flag}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("2 character(s) x 6 frames"),
            "{}",
            stderr(&o)
        );
        assert!(std::fs::metadata(&out).unwrap().len() > 100);
    }
    let o = run(&[
        "render",
        "--input",
        s(&frames),
        "--frames",
        s(&frames),
        "--out",
        "x.png",
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "one flag, given twice: {}",
        stderr(&o)
    );
    let help = String::from_utf8_lossy(&run(&["render", "--help"]).stdout).into_owned();
    assert!(
        help.contains("--input <IN.npy>") && !help.contains("--frames"),
        "{help}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 31: the progress line is drawn only on a terminal; a long run with stderr piped (as here)
/// prints the one-line summary alone.
#[test]
fn no_progress_line_without_a_terminal() {
    let dir = tmp("progress");
    let out = dir.join("long.npy");
    let o = run(&[
        "generate",
        "--model",
        "tests/fixtures/rnn-gan.safetensors",
        "--frames",
        "12000",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        !e.contains('\r') && !e.contains("frames/s") && !e.contains('\x1b'),
        "{e:?}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    let strip = dir.join("long.png");
    let o = run(&["render", "--input", s(&out), "--out", s(&strip)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stderr(&o).lines().count(), 1, "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}
