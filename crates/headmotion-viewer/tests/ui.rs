//! Headless UI tests of the viewer with egui_kittest: widgets are found by their accessible
//! labels and driven like a user would (clicks, slider values, typed text). No display needed.

use std::path::{Path, PathBuf};

use egui::accesskit::Role;
use egui_kittest::kittest::NodeT as _;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use headmotion::KvStorage;
use headmotion_viewer::ViewerApp;

/// The repository root (holds `assets/` and `tests/fixtures/`).
fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("..")
}

/// A project folder of our own, independent of what `assets/` ships: two tiny test models
/// (an RNN and a Transformer, from `tests/fixtures/`) in `assets/models/` and the fixture face
/// in `assets/faces/`.
fn fixture_root(name: &str) -> TempRoot {
    let root = tmp(&format!("root-{name}"));
    let fx = repo_root().join("tests").join("fixtures");
    std::fs::create_dir_all(root.join("assets/models")).unwrap();
    std::fs::create_dir_all(root.join("assets/faces")).unwrap();
    for m in ["rnn-gan", "transformer-window"] {
        std::fs::copy(
            fx.join(format!("{m}.safetensors")),
            root.join(format!("assets/models/{m}.safetensors")),
        )
        .unwrap();
    }
    std::fs::copy(
        fx.join("reference_face.json"),
        root.join("assets/faces/reference.json"),
    )
    .unwrap();
    TempRoot(root)
}

/// A temporary folder removed when dropped (also when the test fails).
struct TempRoot(PathBuf);

impl Drop for TempRoot {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A harness whose clock advances one 25 fps frame per UI step.
fn harness(app: ViewerApp) -> Harness<'static, ViewerApp> {
    Harness::builder()
        .with_size(egui::vec2(1100.0, 900.0))
        .with_step_dt(1.0 / 25.0)
        .build_ui_state(|ui, app: &mut ViewerApp| app.ui(ui), app)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hm-viewer-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn opens_on_a_model_and_plays_at_a_fixed_step() {
    let mut h = harness(ViewerApp::new(Some(repo_root())));
    assert!(
        h.state().model().is_some(),
        "a model loaded: {:?}",
        h.state().error()
    );
    assert!(h.state().is_playing());
    assert!(
        h.state().frame_index() < 5,
        "building the harness runs a few frames"
    );
    // the clock has started; each UI step is 1/25 s = one frame, whatever the repaint rate
    let f0 = h.state().frame_index();
    h.run_steps(10);
    let f = h.state().frame_index() - f0;
    assert!((9..=11).contains(&f), "10 frame periods gave {f} frames");
    let first = *h.state().frame(0).unwrap();
    h.run_steps(5);
    assert_ne!(first, *h.state().frame(0).unwrap(), "the face moves");
    assert!(h.state().speed_history().len() >= 10);
    assert!(
        h.state().canvas_size()[0] > 100,
        "drew into a canvas: {:?}",
        h.state().canvas_size()
    );
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
}

#[test]
fn pause_stops_and_step_advances_exactly_one() {
    let root = fixture_root("pause");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    h.run_steps(4);
    h.get_by_label("Pause").click();
    h.run();
    assert!(!h.state().is_playing());
    let f = h.state().frame_index();
    h.run_steps(20);
    assert_eq!(h.state().frame_index(), f, "paused: no frames");
    h.get_by_label("Step").click();
    h.run();
    assert_eq!(h.state().frame_index(), f + 1, "one step is one frame");
    h.get_by_label("Play").click();
    h.run_steps(10);
    assert!(h.state().frame_index() > f + 5);
    h.get_by_label("Restart").click();
    h.step();
    assert!(h.state().frame_index() <= 1);
}

#[test]
fn noise_sliders_change_the_animator_settings() {
    let root = fixture_root("sliders");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    assert_eq!(h.state().live_settings().unwrap().flip_prob, 0.5);
    h.get_by_role_and_label(Role::Slider, "Partner flip probability")
        .set_value_accesskit(0.25);
    h.get_by_role_and_label(Role::Slider, "Translation range")
        .set_value_accesskit(0.0);
    h.get_by_role_and_label(Role::Slider, "Initial velocity")
        .set_value_accesskit(0.03);
    h.get_by_role_and_label(Role::Slider, "Rescale minimum")
        .set_value_accesskit(0.5);
    h.step();
    let live = h.state().live_settings().unwrap();
    assert_eq!(live.flip_prob, 0.25);
    assert_eq!(live.translate, 0.0);
    assert!((live.init_vel - 0.03).abs() < 1e-6, "{live:?}");
    assert_eq!(live.rescale_min, 0.5);
    assert_eq!(h.state().settings(), live);
    h.get_by_label("Default noise").click();
    h.step();
    assert_eq!(
        h.state().live_settings().unwrap(),
        headmotion::NoiseSettings::default()
    );
}

#[test]
fn every_slider_explains_itself_on_hover() {
    let root = fixture_root("tooltips");
    let h = harness(ViewerApp::new(Some(root.0.clone())));
    for (slider, says) in [
        ("Partner flip probability", "mirror image"),
        ("Rescale minimum", "scaled by a random factor"),
        ("Translation range", "free room"),
        ("Initial velocity", "random speed"),
        ("Slow sway (model has none)", "has none"),
        ("Activity (model has none)", "no activity envelope"),
        ("Mode origin (landmark model)", "no expression modes"),
        ("Playback speed", "25 fps"),
        ("Characters", "batched crowd step"),
    ] {
        // the tooltip text is the slider's accessible description (what a hover shows)
        let node = h.get_by_role_and_label(Role::Slider, slider);
        let text = node.accesskit_node().description().unwrap_or_default();
        assert!(
            text.contains(says),
            "`{slider}` has no tooltip saying `{says}`: {text:?}"
        );
    }
}

#[test]
fn slow_sway_slider_drives_a_slow_model() {
    // a model with a slow layer (SPEC 9.8) enables the slider; its value reaches the animator
    let root = fixture_root("slow");
    let fx = repo_root().join("tests").join("fixtures");
    for m in std::fs::read_dir(root.0.join("assets/models")).unwrap() {
        std::fs::remove_file(m.unwrap().path()).unwrap();
    }
    std::fs::copy(
        fx.join("rnn-semantic-slow.safetensors"),
        root.0.join("assets/models/rnn-semantic-slow.safetensors"),
    )
    .unwrap();
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    assert!(h.state().model_has_slow(), "{:?}", h.state().error());
    let node = h.get_by_role_and_label(Role::Slider, "Slow sway");
    let text = node.accesskit_node().description().unwrap_or_default();
    assert!(text.contains("slow random drift"), "{text:?}");
    assert!(!node.accesskit_node().is_disabled());
    node.set_value_accesskit(0.5);
    h.step();
    assert_eq!(h.state().live_settings().unwrap().slow, 0.5);
    h.run_steps(5);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
}

#[test]
fn activity_slider_drives_a_model_with_an_envelope() {
    // a model with an activity envelope (SPEC 9.9) enables the slider at 1; its value reaches the
    // animator, "Default noise" brings 1 back
    let root = fixture_root("activity");
    let fx = repo_root().join("tests").join("fixtures");
    for m in std::fs::read_dir(root.0.join("assets/models")).unwrap() {
        std::fs::remove_file(m.unwrap().path()).unwrap();
    }
    std::fs::copy(
        fx.join("rnn-semantic-activity.safetensors"),
        root.0
            .join("assets/models/rnn-semantic-activity.safetensors"),
    )
    .unwrap();
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    assert!(h.state().model_has_activity(), "{:?}", h.state().error());
    let node = h.get_by_role_and_label(Role::Slider, "Activity");
    let text = node.accesskit_node().description().unwrap_or_default();
    assert!(
        text.contains("differ in liveliness and move in bursts")
            && text.contains("0 = every character moves evenly")
            && text.contains("1 = as shipped"),
        "{text:?}"
    );
    assert!(!node.accesskit_node().is_disabled());
    assert_eq!(node.accesskit_node().numeric_value(), Some(1.0));
    node.set_value_accesskit(0.0);
    h.step();
    assert_eq!(h.state().live_settings().unwrap().activity, 0.0);
    h.run_steps(3);
    h.get_by_role_and_label(Role::Slider, "Activity")
        .set_value_accesskit(2.5);
    h.step();
    assert_eq!(h.state().live_settings().unwrap().activity, 2.5);
    h.get_by_label("Default noise").click();
    h.step();
    assert_eq!(h.state().live_settings().unwrap().activity, 1.0);
    h.run_steps(5);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
}

#[test]
fn activity_slider_is_disabled_for_a_model_without_an_envelope() {
    let root = fixture_root("activity-none");
    let h = harness(ViewerApp::new(Some(root.0.clone())));
    assert!(!h.state().model_has_activity());
    let node = h.get_by_role_and_label(Role::Slider, "Activity (model has none)");
    assert!(node.accesskit_node().is_disabled());
}

#[test]
fn mode_origin_slider_starts_at_the_models_own_and_overrides_it() {
    // a semantic model trained with m = 0.5 (config key `mode_origin`, SPEC 9.5): the slider starts
    // there, moving it overrides the model's own, "Default noise" goes back to it
    let root = fixture_root("origin");
    let fx = repo_root().join("tests").join("fixtures");
    for m in std::fs::read_dir(root.0.join("assets/models")).unwrap() {
        std::fs::remove_file(m.unwrap().path()).unwrap();
    }
    std::fs::copy(
        fx.join("rnn-semantic-origin.safetensors"),
        root.0.join("assets/models/rnn-semantic-origin.safetensors"),
    )
    .unwrap();
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    assert_eq!(
        h.state().model_mode_origin(),
        Some(0.5),
        "{:?}",
        h.state().error()
    );
    assert_eq!(h.state().live_settings().unwrap().mode_origin, None);
    let node = h.get_by_role_and_label(Role::Slider, "Mode origin");
    let text = node.accesskit_node().description().unwrap_or_default();
    assert!(
        text.contains("keeps unusual faces themselves")
            && text.contains("takes effect when a character restarts"),
        "{text:?}"
    );
    assert!(!node.accesskit_node().is_disabled());
    assert_eq!(node.accesskit_node().numeric_value(), Some(0.5));
    node.set_value_accesskit(0.0);
    h.step();
    assert_eq!(h.state().live_settings().unwrap().mode_origin, Some(0.0));
    h.run();
    let node = h.get_by_role_and_label(Role::Slider, "Mode origin");
    assert_eq!(node.accesskit_node().numeric_value(), Some(0.0));
    h.get_by_label("Default noise").click();
    h.step();
    assert_eq!(h.state().live_settings().unwrap().mode_origin, None);
    h.run();
    let node = h.get_by_role_and_label(Role::Slider, "Mode origin");
    assert_eq!(node.accesskit_node().numeric_value(), Some(0.5));
    h.run_steps(5);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
}

#[test]
fn mode_origin_slider_is_disabled_for_a_landmark_model() {
    let root = fixture_root("origin-landmarks");
    let h = harness(ViewerApp::new(Some(root.0.clone())));
    assert_eq!(h.state().model_mode_origin(), None);
    let node = h.get_by_role_and_label(Role::Slider, "Mode origin (landmark model)");
    assert!(node.accesskit_node().is_disabled());
}

#[test]
fn model_picker_switches_models() {
    let root = fixture_root("picker");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    let names = h.state().model_names();
    assert!(names.len() >= 2, "{names:?}");
    let first = h.state().model_name().unwrap().to_string();
    let other = names.iter().find(|n| **n != first).unwrap().clone();
    h.get_by_role_and_label(Role::ComboBox, "Model").click();
    h.run();
    h.get_by_label(&other).click();
    h.run_steps(3);
    assert_eq!(h.state().model_name(), Some(other.as_str()));
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    h.run_steps(5);
    assert!(h.state().frame_index() >= 3, "the new model animates");
}

#[test]
fn bad_files_show_an_error_and_do_not_crash() {
    let dir = tmp("bad");
    let garbage = dir.join("garbage.json");
    std::fs::write(&garbage, "{ this is not json").unwrap();
    let root = fixture_root("bad");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    let face_before = h.state().face_name().to_string();
    for bad in [
        garbage.display().to_string(),
        "/no/such/face.npz".into(),
        dir.join("x.txt").display().to_string(),
    ] {
        h.get_by_label("Face file").set_text_value_accesskit(&bad);
        h.step();
        h.get_by_label("Load face").click();
        h.run_steps(2);
        assert!(h.state().error().is_some(), "{bad}: no error");
        assert!(
            h.query_by_label_contains("error:").is_some(),
            "{bad}: no error label shown"
        );
        assert_eq!(h.state().face_name(), face_before, "the old face stays");
        h.get_by_label("Dismiss").click();
        h.step();
    }
    let bad_model = dir.join("model.safetensors");
    std::fs::write(&bad_model, [0u8; 64]).unwrap();
    let model_before = h.state().model_name().map(str::to_string);
    h.get_by_label("Model file")
        .set_text_value_accesskit(&bad_model.display().to_string());
    h.step();
    h.get_by_label("Load model").click();
    h.run_steps(2);
    assert!(h
        .query_by_label_contains("error: cannot load model")
        .is_some());
    assert_eq!(h.state().model_name().map(str::to_string), model_before);
    h.run_steps(3);
    assert!(h.state().frame_index() > 0, "still animating");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_good_face_file_is_added_and_used() {
    let dir = tmp("good");
    let path = dir.join("pixels.json");
    // the mean face in 640x480 pixel coordinates
    let pts: Vec<[f32; 2]> = headmotion_files::faces::MEAN_FACE
        .iter()
        .map(|p| [p[0] * 400.0 + 100.0, p[1] * 400.0 + 40.0])
        .collect();
    std::fs::write(&path, serde_json::to_string(&pts).unwrap()).unwrap();
    let root = fixture_root("good");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    h.get_by_label("Face file")
        .set_text_value_accesskit(&path.display().to_string());
    h.step();
    h.get_by_label("Load face").click();
    h.run_steps(4);
    assert_eq!(
        h.state().face_name(),
        "pixels.json",
        "{:?}",
        h.state().error()
    );
    let f = h.state().frame(0).unwrap();
    assert!(
        f[30][0] > 100.0 && f[30][0] < 500.0,
        "frames in the face's pixel coordinates: {:?}",
        f[30]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn transformer_kv_cache_picker_restarts_and_animates() {
    let root = fixture_root("kv");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    // the picker is shown for Transformers only
    let names = h.state().model_names();
    let tr = names
        .iter()
        .find(|n| n.contains("transformer"))
        .unwrap()
        .clone();
    let rnn = names.iter().find(|n| n.contains("rnn")).unwrap().clone();
    h.get_by_role_and_label(Role::ComboBox, "Model").click();
    h.run();
    h.get_by_label(&rnn).click();
    h.run_steps(3);
    assert!(!h.state().model_is_transformer());
    assert!(
        h.query_by_label("KV cache").is_none(),
        "no KV picker for an RNN"
    );
    h.get_by_role_and_label(Role::ComboBox, "Model").click();
    h.run();
    h.get_by_label(&tr).click();
    h.run_steps(3);
    assert!(h.state().model_is_transformer());
    assert_eq!(h.state().kv_storage(), KvStorage::F32);
    h.run_steps(5);
    let f32_frames = h.state().frame_index();
    assert!(f32_frames >= 3);
    // choosing i8 restarts the animation, which then plays on
    h.get_by_role_and_label(Role::ComboBox, "KV cache").click();
    h.run();
    h.get_by_label("i8").click();
    h.run_steps(2);
    assert_eq!(h.state().kv_storage(), KvStorage::I8);
    assert!(h.state().frame_index() < f32_frames, "restarted");
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    h.run_steps(6);
    assert!(h.state().frame_index() >= 3, "animates with the i8 cache");
    assert!(h
        .state()
        .frame(0)
        .unwrap()
        .iter()
        .all(|p| p[0].is_finite() && p[1].is_finite()));
}

#[test]
fn seed_crowd_partner_and_speed() {
    let root = fixture_root("crowd");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    let s0 = h.state().seed();
    h.get_by_label("New seed").click();
    h.step();
    assert_ne!(h.state().seed(), s0);
    h.get_by_role_and_label(Role::Slider, "Characters")
        .set_value_accesskit(64.0);
    h.run_steps(4);
    assert_eq!(h.state().characters(), 64);
    assert!(
        h.query_by_label_contains("ms per frame").is_some(),
        "step time shown"
    );
    assert_ne!(
        h.state().frame(0),
        h.state().frame(1),
        "characters differ (seeds s, s+1)"
    );
    h.get_by_label("Show partner").click();
    h.run_steps(2);
    let [w, hgt] = h.state().canvas_size();
    assert!(w > hgt, "partners double the columns: {w}x{hgt}");
    h.get_by_label("Show partner").click();
    h.get_by_role_and_label(Role::Slider, "Characters")
        .set_value_accesskit(256.0);
    h.run_steps(3);
    assert_eq!(h.state().characters(), 256);
    assert!(h.state().frame(255).is_some());
    let step = h.state().step_secs().unwrap();
    eprintln!(
        "256 characters: step {:.3} ms, draw {:.2} ms ({:?} px)",
        step * 1e3,
        h.state().draw_secs() * 1e3,
        h.state().canvas_size()
    );
    assert!(step > 0.0 && h.state().draw_secs() > 0.0);
    // playback speed, on one character (a big crowd may not keep up on a loaded machine: the
    // viewer then drops frames on purpose, see STEP_BUDGET_SECS)
    h.get_by_role_and_label(Role::Slider, "Characters")
        .set_value_accesskit(1.0);
    h.get_by_role_and_label(Role::Slider, "Playback speed")
        .set_value_accesskit(2.0);
    h.step();
    h.get_by_label("Restart").click();
    h.step();
    h.run_steps(10);
    let f = h.state().frame_index();
    assert!(
        (17..=20).contains(&f),
        "2x speed: {f} frames in 9-10 periods"
    );
}

#[test]
fn exports_the_next_seconds_as_gif() {
    let dir = tmp("gif");
    let path = dir.join("clip.gif");
    let root = fixture_root("gif");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    h.get_by_label("GIF seconds").set_value_accesskit(0.4);
    h.get_by_label("GIF path")
        .set_text_value_accesskit(&path.display().to_string());
    h.step();
    h.get_by_label("Export GIF").click();
    h.run_steps(14);
    let msg = h.state_mut().wait_for_export().unwrap();
    assert!(msg.contains("exported"), "{msg}");
    assert!(msg.contains("10 frames"), "{msg}");
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    // a folder that does not exist is an error in the window
    h.get_by_label("GIF path")
        .set_text_value_accesskit("/no/such/folder/x.gif");
    h.step();
    h.get_by_label("Export GIF").click();
    h.run_steps(2);
    assert!(h.state().error().unwrap().contains("does not exist"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn without_assets_the_window_says_so() {
    let dir = tmp("empty");
    let mut h = harness(ViewerApp::new(Some(dir.clone())));
    h.run_steps(3);
    assert!(h.state().model().is_none());
    assert!(h.query_by_label_contains("error:").is_some());
    assert!(h.query_by_label_contains("no animation").is_some());
    h.get_by_label("Step").click();
    h.get_by_label("Export GIF").click();
    h.run_steps(2);
    let mut none = harness(ViewerApp::new(None));
    none.run_steps(2);
    assert!(none.state().error().unwrap().contains("assets"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A version-2 semantic model loads and animates; the bound count of the shown character is on
/// screen (and absent for landmark models).
#[test]
fn semantic_models_animate_and_show_the_bound_count() {
    let root = tmp("root-semantic");
    let fx = repo_root().join("tests").join("fixtures");
    std::fs::create_dir_all(root.join("assets/models")).unwrap();
    std::fs::create_dir_all(root.join("assets/faces")).unwrap();
    std::fs::copy(
        fx.join("rnn-semantic.safetensors"),
        root.join("assets/models/rnn-semantic.safetensors"),
    )
    .unwrap();
    std::fs::copy(
        fx.join("reference_face.json"),
        root.join("assets/faces/reference.json"),
    )
    .unwrap();
    let root = TempRoot(root);
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    h.run_steps(10);
    assert!(h.state().error().is_none(), "{:?}", h.state().error());
    assert!(h.state().frame_index() >= 5, "the semantic model animates");
    let n = h
        .state()
        .bound_engaged()
        .expect("a semantic model has a bound count");
    assert!(n <= h.state().frame_index());
    assert!(h.query_by_label_contains("bound engaged").is_some());
    let landmark = fixture_root("semantic-landmark");
    let mut h = harness(ViewerApp::new(Some(landmark.0.clone())));
    h.run_steps(3);
    assert_eq!(h.state().bound_engaged(), None);
    assert!(h.query_by_label_contains("bound engaged").is_none());
}

#[test]
fn smooth_playback_interpolates_only_on_fast_displays() {
    let root = fixture_root("smooth");
    let mut h = harness(ViewerApp::new(Some(root.0.clone())));
    h.run_steps(6);
    assert!(h.state().smooth(), "smoothing is on by default");
    // the harness repaints at 25 Hz: whole frames, no added delay
    assert_eq!(h.state().render_alpha(1.0 / 25.0), 1.0);
    // a 144 Hz display draws the fraction of the frame period elapsed
    let a = h.state().render_alpha(1.0 / 144.0);
    assert!((0.0..=1.0).contains(&a), "{a}");
    assert_eq!(h.state().render_alpha(f32::NAN), 1.0);
    assert_eq!(h.state().render_alpha(0.0), 1.0);
    h.get_by_label("Smooth (interpolate to the display rate)")
        .click();
    h.run_steps(2);
    assert!(!h.state().smooth());
    assert_eq!(h.state().render_alpha(1.0 / 144.0), 1.0);
    h.get_by_label("Pause").click();
    h.run();
    h.state_mut().set_smooth(true);
    assert_eq!(
        h.state().render_alpha(1.0 / 144.0),
        1.0,
        "paused: the current frame"
    );
}
