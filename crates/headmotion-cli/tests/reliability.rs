//! Hostile inputs through the real binary (issue 29): extreme and unstable models, outputs that
//! cannot be written, faces that are not files or not faces; and the streaming writer gives the same
//! frames as generating in memory.

use std::path::Path;
use std::sync::Arc;

use headmotion::weights;
use headmotion_cli::{generate, npy};

mod common;
use common::{repo_root, run, s, stderr, tmp};

const FIXTURE: &str = "tests/fixtures/rnn-gan.safetensors";

/// The landmark RNN fixture with every network value replaced by `f(tensor name)`, written to `path`.
fn write_model(path: &Path, f: impl Fn(&str) -> f32) {
    let bytes = std::fs::read(repo_root().join(FIXTURE)).unwrap();
    let (info, mut set) = weights::read(&bytes).unwrap();
    for (n, (_, values)) in set.iter_mut() {
        values.iter_mut().for_each(|v| *v = f(n));
    }
    std::fs::write(path, weights::write(&info, &set, headmotion::Dtype::F32)).unwrap();
}

#[test]
fn extreme_weights_are_refused_at_load_and_nothing_is_written() {
    let dir = tmp("rel-1e30");
    let model = dir.join("1e30.safetensors");
    write_model(&model, |_| 1e30);
    let out = dir.join("o.json");
    let o = run(&[
        "generate",
        "--model",
        s(&model),
        "--face",
        "mean",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("200-frame roll-out") && err.contains("not finite"),
        "{err}"
    );
    assert!(!out.exists(), "no output for a refused model");
    let o = run(&["info", s(&model)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_model_that_diverges_late_restarts_writes_finite_frames_and_exits_1() {
    let dir = tmp("rel-late");
    let model = dir.join("late.safetensors");
    // constant velocity 1e36 per frame: finite through the load check, infinite near frame 341
    write_model(&model, |n| if n == "out.fc3.bias" { 1e36 } else { 0.0 });
    let out = dir.join("o.json");
    let args = [
        "generate",
        "--model",
        s(&model),
        "--face",
        "mean",
        "--frames",
        "400",
    ];
    let o = run(&[&args[..], &["--out", s(&out)]].concat());
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("; 1 restart(s) after a non-finite state"),
        "{err}"
    );
    assert!(err.contains("1 character(s) restarted 1 time(s)"), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let values: Vec<f64> = v["streams"][0]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|f| f.as_array().unwrap().iter())
        .flat_map(|p| p.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect();
    assert_eq!(
        values.len(),
        400 * 136,
        "every value a finite number (JSON has no NaN)"
    );
    // a healthy model reports 0 and exits 0
    let o = run(&[
        "generate",
        "--model",
        FIXTURE,
        "--face",
        "mean",
        "--frames",
        "50",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("; 0 restart(s)"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_unwritable_output_fails_before_generating() {
    let dir = tmp("rel-outdir");
    let as_dir = dir.join("x.json");
    std::fs::create_dir_all(&as_dir).unwrap();
    for out in [as_dir.clone(), dir.join("no/such/dir/o.npy")] {
        let t0 = std::time::Instant::now();
        let o = run(&[
            "generate",
            "--model",
            FIXTURE,
            "--frames",
            "1000000",
            "--out",
            s(&out),
        ]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(stderr(&o).contains("cannot write"), "{}", stderr(&o));
        // generating a million frames first takes far longer than this
        assert!(t0.elapsed().as_secs_f64() < 10.0, "{:?}", t0.elapsed());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn faces_that_are_not_files_too_large_or_degenerate_are_named_errors() {
    let dir = tmp("rel-faces");
    let big = dir.join("big.json");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(headmotion_cli::faces::MAX_FACE_FILE_BYTES + 1)
        .unwrap();
    let zeros = dir.join("zeros.json");
    std::fs::write(
        &zeros,
        serde_json::to_string(&vec![[0.0, 0.0]; 68]).unwrap(),
    )
    .unwrap();
    let as_dir = dir.join("folder.json");
    std::fs::create_dir_all(&as_dir).unwrap();
    let line = dir.join("line.json");
    let pts: Vec<[f32; 2]> = (0..68)
        .map(|i| [i as f32 * 4.0, 100.0 + i as f32 * 2.0])
        .collect();
    std::fs::write(&line, serde_json::to_string(&pts).unwrap()).unwrap();
    let mut cases = vec![
        (big, "larger than the 16777216 bytes"),
        (as_dir, "not a regular file"),
        (zeros, "all 68 points coincide"),
        (line, "lie on a line"),
    ];
    #[cfg(unix)]
    if Path::new("/dev/zero").exists() {
        let link = dir.join("zero.json");
        std::os::unix::fs::symlink("/dev/zero", &link).unwrap();
        cases.push((link, "not a regular file"));
    }
    let out = dir.join("o.npy");
    for (face, needle) in cases {
        let t0 = std::time::Instant::now();
        let o = run(&[
            "generate",
            "--model",
            FIXTURE,
            "--face",
            s(&face),
            "--out",
            s(&out),
        ]);
        assert_eq!(
            o.status.code(),
            Some(1),
            "{}: {}",
            face.display(),
            stderr(&o)
        );
        assert!(
            stderr(&o).contains(needle),
            "{}: {}",
            face.display(),
            stderr(&o)
        );
        assert!(t0.elapsed().as_secs_f64() < 10.0);
        assert!(!out.exists());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn streamed_files_hold_the_frames_generated_in_memory() {
    // 3 characters x 30,000 frames: more than BUFFER_FRAMES, so characters go in groups (2, then 1)
    let frames = 30_000;
    assert!(3 * frames > generate::BUFFER_FRAMES && 2 * frames <= generate::BUFFER_FRAMES);
    let dir = tmp("rel-stream");
    let model = Arc::new(headmotion::Model::load(repo_root().join(FIXTURE)).unwrap());
    let face = headmotion_cli::faces::MEAN_FACE;
    let streams = generate::generate(
        model,
        Path::new(FIXTURE),
        &face,
        0,
        frames,
        3,
        headmotion::NoiseSettings::default(),
    )
    .unwrap();
    let out = dir.join("o.npy");
    let f = frames.to_string();
    let o = run(&[
        "generate",
        "--model",
        FIXTURE,
        "--face",
        "mean",
        "--frames",
        &f,
        "--characters",
        "3",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let arr = npy::parse(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(arr.shape, vec![3, frames, 68, 2]);
    let expected: Vec<f32> = streams
        .iter()
        .flatten()
        .flatten()
        .flatten()
        .copied()
        .collect();
    assert!(
        arr.data == expected,
        "the streamed npy equals the in-memory frames"
    );
    // json and csv carry the same numbers (a short run: 3 x 40)
    let short = &streams.iter().map(|s| s[..40].to_vec()).collect::<Vec<_>>();
    for ext in ["json", "csv"] {
        let out = dir.join(format!("o.{ext}"));
        let o = run(&[
            "generate",
            "--model",
            FIXTURE,
            "--face",
            "mean",
            "--frames",
            "40",
            "--characters",
            "3",
            "--out",
            s(&out),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&out).unwrap();
        let got: Vec<f32> = if ext == "json" {
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(
                (v["characters"].as_u64(), v["frames"].as_u64()),
                (Some(3), Some(40))
            );
            v["streams"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(|s| s.as_array().unwrap().iter())
                .flat_map(|f| f.as_array().unwrap().iter())
                .flat_map(|p| {
                    p.as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_f64().unwrap() as f32)
                })
                .collect()
        } else {
            text.lines()
                .skip(1)
                .flat_map(|l| {
                    l.split(',')
                        .skip(2)
                        .map(|x| x.parse::<f32>().unwrap())
                        .collect::<Vec<_>>()
                })
                .collect()
        };
        let want: Vec<f32> = short
            .iter()
            .flatten()
            .flatten()
            .flatten()
            .copied()
            .collect();
        assert!(got == want, "{ext}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
