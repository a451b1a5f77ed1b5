//! Finding the shipped models and reference faces.
//!
//! The asset folder is, in this order (the first that applies wins):
//! 1. an explicit folder: `--assets DIR` on the command line ([`find_root_with`]), else the environment
//!    variable `HEADMOTION_ASSETS` ([`ASSETS_ENV`]); it must exist (a wrong one is an error, never
//!    silently replaced);
//! 2. the nearest ancestor of the current directory, then of the executable's folder, that actually
//!    holds `assets/models/` (a folder merely called `assets/`, such as a game project's own, is
//!    passed over);
//! 3. this crate's source tree (`CARGO_MANIFEST_DIR/../..`), when it is still there.
//!
//! A "root" is either a project folder holding `assets/` or an asset folder itself (holding
//! `models/` and `faces/`), see [`assets_dir`]. Models are every `*.safetensors` in the `models/`
//! folder (baselines included) whose metadata `kind` is a SUHMo generator (`suhmo-rnn`,
//! `suhmo-transformer`; other kinds, such as the Python-only comparison models, are skipped
//! with a note); when there is none, the tiny random test models of `tests/fixtures/`
//! are listed instead (parity fixtures `*.fixture.safetensors` excluded) with a note saying so.
//! `models/DEFAULT`, when present, names the default model (its file stem); otherwise the
//! default is ranked by name (see `default_rank`).
//! Faces are `faces/*.json|npy` (a shipped `mean*` face first), else
//! `tests/fixtures/reference_face.json`, plus the built-in mean face when no mean face is shipped.

use std::path::{Path, PathBuf};

use crate::error::Error;
use crate::faces::{self, Points};

/// A model file that can be offered in a picker.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelEntry {
    /// Display name: the file stem.
    pub name: String,
    /// The `.safetensors` file.
    pub path: PathBuf,
}

/// The models found under a project root.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelCatalog {
    /// Sorted by name, the default first.
    pub models: Vec<ModelEntry>,
    /// Set when the list is not the shipped models (the test fixtures stood in), or when some
    /// files were skipped.
    pub note: Option<String>,
    /// Files left out because their metadata names another kind of model (for example the
    /// Python-only comparison models): `(file name, kind)`.
    pub skipped: Vec<(String, String)>,
}

/// Generator kinds this project's Rust crates run.
const GENERATOR_KINDS: [&str; 2] = ["suhmo-rnn", "suhmo-transformer"];

/// The `kind` of a safetensors file's `__metadata__`, read from the header only (the first
/// `8 + n` bytes). `None` when the header cannot be read or has no `kind`.
pub fn peek_kind(path: &Path) -> Option<String> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).ok()?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).ok()?;
    let n = u64::from_le_bytes(len);
    if n > 100 * 1024 * 1024 {
        return None;
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&header).ok()?;
    v.get("__metadata__")?
        .get("kind")?
        .as_str()
        .map(str::to_string)
}

/// Where a reference face comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FaceSource {
    /// A face file, read with [`faces::load_face`].
    File(PathBuf),
    /// [`faces::MEAN_FACE`].
    BuiltinMean,
}

/// A reference face that can be offered in a picker.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaceEntry {
    /// Display name.
    pub name: String,
    /// Where it comes from.
    pub source: FaceSource,
}

impl FaceEntry {
    /// The built-in mean face.
    pub fn mean() -> Self {
        FaceEntry {
            name: "mean face (built-in)".into(),
            source: FaceSource::BuiltinMean,
        }
    }

    /// Read the face's 68 points (the first face for a sequence file).
    ///
    /// # Errors
    /// As [`faces::load_face`].
    pub fn load(&self) -> Result<Points, Error> {
        match &self.source {
            FaceSource::File(p) => faces::load_face(p, None),
            FaceSource::BuiltinMean => Ok(faces::MEAN_FACE),
        }
    }
}

/// Environment variable naming the asset folder (or a project folder holding `assets/`).
pub const ASSETS_ENV: &str = "HEADMOTION_ASSETS";

/// The asset folder of a root: `root/assets` for a project folder, `root` itself when it is an asset
/// folder (holds `models/` but no `assets/models/`).
pub fn assets_dir(root: &Path) -> PathBuf {
    let nested = root.join("assets");
    if !nested.join("models").is_dir() && root.join("models").is_dir() {
        root.to_path_buf()
    } else {
        nested
    }
}

/// Holds shipped models: `assets/models/` (or `models/` for an asset folder given explicitly).
fn holds_models(dir: &Path) -> bool {
    dir.join("assets").join("models").is_dir()
}

/// Find the root as described in the module doc, with no `--assets` given.
pub fn find_root() -> Option<PathBuf> {
    find_root_with(None).ok().flatten()
}

/// Find the root as described in the module doc; `explicit` is `--assets DIR`.
///
/// # Errors
/// [`Error::BadAssets`] when `explicit` (or `HEADMOTION_ASSETS`) is not a folder holding models or
/// faces. `Ok(None)` when nothing is found.
pub fn find_root_with(explicit: Option<&Path>) -> Result<Option<PathBuf>, Error> {
    let from_env = std::env::var_os(ASSETS_ENV)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from);
    let given = match (explicit, from_env) {
        (Some(p), _) => Some((p.to_path_buf(), "--assets")),
        (None, Some(p)) => Some((p, ASSETS_ENV)),
        (None, None) => None,
    };
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        candidates.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            candidates.extend(dir.ancestors().map(Path::to_path_buf));
        }
    }
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("..");
    search(given, &candidates, &source)
}

/// The lookup of the module doc over given places: `given` (an explicit folder and the name of the
/// flag or variable it came from), the ancestors to try in order, and the source tree.
fn search(
    given: Option<(PathBuf, &'static str)>,
    candidates: &[PathBuf],
    source: &Path,
) -> Result<Option<PathBuf>, Error> {
    if let Some((dir, what)) = given {
        let a = assets_dir(&dir);
        if !dir.is_dir() || !(a.join("models").is_dir() || a.join("faces").is_dir()) {
            return Err(Error::BadAssets { path: dir, what });
        }
        return Ok(Some(dir));
    }
    if let Some(found) = candidates.iter().find(|d| holds_models(d)) {
        return Ok(Some(found.clone()));
    }
    let source_ok = holds_models(source) || source.join("tests").join("fixtures").is_dir();
    Ok(source_ok.then(|| source.to_path_buf()))
}

/// `*.ext` files directly in `dir`, sorted by path; an absent folder gives an empty list.
fn files_with_ext(dir: &Path, exts: &[&str]) -> Vec<PathBuf> {
    let Ok(read) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut out: Vec<PathBuf> = read
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| exts.iter().any(|x| e.eq_ignore_ascii_case(x)))
        })
        .collect();
    out.sort();
    out
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The model stem named by `assets/models/DEFAULT` (first non-empty, non-`#` line), if any: the
/// project's explicit choice of the default model, which wins over the name ranking below.
fn default_model_name(models_dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(models_dir.join("DEFAULT")).ok()?;
    text.lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.trim_end_matches(".safetensors").to_owned())
}

/// How much a model name looks like the main shipped model (lower is better): `default` in the
/// name first, then full SUHMo (not a baseline or ablation), the RNN before the Transformer,
/// `gan`/`suhmo` in the name before other names.
fn default_rank(name: &str) -> u32 {
    let n = name.to_ascii_lowercase();
    if n.contains("default") {
        return 0;
    }
    let baseline = ["l2", "delta", "no-", "no_", "ablation", "baseline"]
        .iter()
        .any(|b| n.contains(b));
    let rnn = n.contains("rnn") || n.contains("lstm");
    let gan = n.contains("gan") || n.contains("suhmo");
    1 + 4 * u32::from(baseline) + 2 * u32::from(!rnn) + u32::from(!gan)
}

/// List the models under `root` (see the module doc).
///
/// # Errors
/// [`Error::NoModels`] when neither folder holds a model.
pub fn list_models(root: &Path) -> Result<ModelCatalog, Error> {
    let mut skipped = Vec::new();
    let mut to_entries = |paths: Vec<PathBuf>| -> Vec<ModelEntry> {
        let mut v: Vec<ModelEntry> = paths
            .into_iter()
            .filter(|p| !p.to_string_lossy().ends_with(".fixture.safetensors"))
            .filter(|p| match peek_kind(p) {
                // unreadable headers stay listed: loading them shows the precise error
                Some(kind) if !GENERATOR_KINDS.contains(&kind.as_str()) => {
                    let file = p
                        .file_name()
                        .map_or_else(String::new, |f| f.to_string_lossy().into_owned());
                    skipped.push((file, kind));
                    false
                }
                _ => true,
            })
            .map(|p| ModelEntry {
                name: stem(&p),
                path: p,
            })
            .collect();
        v.sort_by(|a, b| {
            default_rank(&a.name)
                .cmp(&default_rank(&b.name))
                .then(a.name.cmp(&b.name))
        });
        v
    };
    let models_dir = assets_dir(root).join("models");
    let shipped = to_entries(files_with_ext(&models_dir, &["safetensors"]));
    let fixtures = if shipped.is_empty() {
        to_entries(files_with_ext(
            &root.join("tests").join("fixtures"),
            &["safetensors"],
        ))
    } else {
        Vec::new()
    };
    let skipped_note = (!skipped.is_empty()).then(|| {
        let list: Vec<String> = skipped
            .iter()
            .map(|(f, k)| format!("{f} (kind {k})"))
            .collect();
        format!(
            "skipped {}: not a SUHMo generator this viewer can run",
            list.join(", ")
        )
    });
    if !shipped.is_empty() {
        let mut shipped = shipped;
        if let Some(name) = default_model_name(&models_dir) {
            if let Some(i) = shipped.iter().position(|m| m.name == name) {
                let entry = shipped.remove(i);
                shipped.insert(0, entry);
            }
        }
        return Ok(ModelCatalog {
            models: shipped,
            note: skipped_note,
            skipped,
        });
    }
    if fixtures.is_empty() {
        return Err(Error::NoModels {
            root: root.to_path_buf(),
        });
    }
    let mut note = String::from(
        "no trained model in assets/models: showing the tiny random test models of tests/fixtures \
         (their motion is noise, not learned)",
    );
    if let Some(s) = skipped_note {
        note.push_str("; ");
        note.push_str(&s);
    }
    Ok(ModelCatalog {
        models: fixtures,
        note: Some(note),
        skipped,
    })
}

/// List the reference faces under `root`: the shipped faces (or the test fixture face), a
/// shipped mean face first, else the built-in mean face last. Never empty.
pub fn list_faces(root: Option<&Path>) -> Vec<FaceEntry> {
    let mut out = Vec::new();
    if let Some(root) = root {
        let shipped = files_with_ext(&assets_dir(root).join("faces"), &["json", "npy"]);
        if shipped.is_empty() {
            let fx = root
                .join("tests")
                .join("fixtures")
                .join("reference_face.json");
            if fx.is_file() {
                out.push(FaceEntry {
                    name: "reference_face (test fixture)".into(),
                    source: FaceSource::File(fx),
                });
            }
        }
        out.extend(shipped.into_iter().map(|p| FaceEntry {
            name: stem(&p),
            source: FaceSource::File(p),
        }));
    }
    // a shipped mean face goes first; the built-in one is added (last) only when none is shipped
    out.sort_by_key(|f| !f.name.to_ascii_lowercase().contains("mean"));
    if !out
        .first()
        .is_some_and(|f| f.name.to_ascii_lowercase().contains("mean"))
    {
        out.push(FaceEntry::mean());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lookup_skips_a_foreign_assets_folder_and_honours_explicit_folders() {
        // issue 17: a game project has its own assets/ (no models/): it must not be taken for ours
        let base = tmpdir("lookup");
        let game = base.join("game");
        let ours = base.join("hm");
        std::fs::create_dir_all(game.join("assets/textures")).unwrap();
        std::fs::create_dir_all(ours.join("assets/models")).unwrap();
        std::fs::create_dir_all(ours.join("assets/faces")).unwrap();
        let source = base.join("no-source-tree");
        let ancestors: Vec<PathBuf> = game
            .join("src")
            .ancestors()
            .map(Path::to_path_buf)
            .collect();
        assert_eq!(search(None, &ancestors, &source).unwrap(), None);
        // the nearest ancestor that holds assets/models wins
        std::fs::create_dir_all(base.join("assets/models")).unwrap();
        assert_eq!(
            search(None, &ancestors, &source).unwrap(),
            Some(base.clone())
        );
        std::fs::create_dir_all(game.join("assets/models")).unwrap();
        assert_eq!(
            search(None, &ancestors, &source).unwrap(),
            Some(game.join("src").parent().unwrap().to_path_buf())
        );
        // explicit folders: a project folder or an asset folder itself; a wrong one is an error
        let explicit = |p: &Path| search(Some((p.to_path_buf(), "--assets")), &ancestors, &source);
        assert_eq!(explicit(&ours).unwrap(), Some(ours.clone()));
        assert_eq!(
            explicit(&ours.join("assets")).unwrap(),
            Some(ours.join("assets"))
        );
        assert_eq!(assets_dir(&ours), ours.join("assets"));
        assert_eq!(assets_dir(&ours.join("assets")), ours.join("assets"));
        for bad in [base.join("missing"), game.join("assets/textures")] {
            let e = explicit(&bad).unwrap_err();
            assert!(matches!(e, Error::BadAssets { .. }), "{e:?}");
            assert!(e.to_string().contains("--assets"), "{e}");
        }
        // the source tree is the last resort
        std::fs::create_dir_all(source.join("assets/models")).unwrap();
        assert_eq!(search(None, &[], &source).unwrap(), Some(source.clone()));
        std::fs::remove_dir_all(&base).unwrap();
    }

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hm-assets-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn models_prefer_assets_and_rank_default() {
        let root = tmpdir("models");
        assert!(matches!(list_models(&root), Err(Error::NoModels { .. })));
        let fx = root.join("tests/fixtures");
        std::fs::create_dir_all(&fx).unwrap();
        for n in [
            "tiny_rnn.safetensors",
            "tiny_rnn.fixture.safetensors",
            "reference_face.json",
        ] {
            std::fs::write(fx.join(n), b"x").unwrap();
        }
        let cat = list_models(&root).unwrap();
        assert_eq!(cat.models.len(), 1);
        assert!(cat.note.is_some());
        // a comparison model of another kind in assets/models is skipped, with a note
        let am = root.join("assets/models");
        std::fs::create_dir_all(&am).unwrap();
        let header = br#"{"__metadata__":{"format":"x","kind":"actor"}}"#;
        let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
        bytes.extend_from_slice(header);
        std::fs::write(am.join("actor.safetensors"), &bytes).unwrap();
        assert_eq!(
            peek_kind(&am.join("actor.safetensors")).as_deref(),
            Some("actor")
        );
        let cat = list_models(&root).unwrap();
        assert_eq!(cat.models.len(), 1, "fell back to the fixtures");
        assert_eq!(
            cat.skipped,
            vec![("actor.safetensors".to_string(), "actor".to_string())]
        );
        assert!(cat
            .note
            .as_deref()
            .unwrap()
            .contains("skipped actor.safetensors"));
        for n in [
            "suhmo-transformer.safetensors",
            "l2-rnn.safetensors",
            "suhmo-rnn.safetensors",
            "notes.txt",
        ] {
            std::fs::write(am.join(n), b"x").unwrap();
        }
        let cat = list_models(&root).unwrap();
        let names: Vec<&str> = cat.models.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["suhmo-rnn", "suhmo-transformer", "l2-rnn"]);
        // assets/models/DEFAULT names the default explicitly; a name that is not listed is ignored
        std::fs::write(
            am.join("DEFAULT"),
            "# the default model\nl2-rnn.safetensors\n",
        )
        .unwrap();
        let first = |root: &Path| list_models(root).unwrap().models[0].name.clone();
        assert_eq!(first(&root), "l2-rnn");
        std::fs::write(am.join("DEFAULT"), "missing\n").unwrap();
        assert_eq!(first(&root), "suhmo-rnn");
        std::fs::remove_file(am.join("DEFAULT")).unwrap();
        assert!(
            cat.note.unwrap().starts_with("skipped actor"),
            "only the skipped file is noted"
        );
        let faces = list_faces(Some(&root));
        assert_eq!(faces.len(), 2, "{faces:?}");
        assert_eq!(faces.last().unwrap().source, FaceSource::BuiltinMean);
        let af = root.join("assets/faces");
        std::fs::create_dir_all(&af).unwrap();
        for n in ["alice.json", "mean.json", "notes.md"] {
            std::fs::write(af.join(n), b"[]").unwrap();
        }
        let names: Vec<String> = list_faces(Some(&root))
            .into_iter()
            .map(|f| f.name)
            .collect();
        assert_eq!(
            names,
            ["mean", "alice"],
            "shipped mean first, no built-in duplicate, fixture face not used"
        );
        std::fs::remove_dir_all(&root).unwrap();
    }
}
