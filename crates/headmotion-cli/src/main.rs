//! `headmotion`: generate head motion from a still face on the command line.
//!
//! ```text
//! headmotion generate [--model M] [--face F] [--seed S] [--frames N] --out PATH ...
//! headmotion info [M]
//! headmotion list
//! headmotion render --frames IN.npy --out OUT.png|gif
//! headmotion bench [...]
//! ```
//! Run `headmotion <command> --help` for each command's options. Exit codes: 0 success, 1 a
//! failure reading or writing files or loading a model, 2 bad command-line arguments.

use std::path::PathBuf;
use std::process::ExitCode;

use headmotion_cli::generate::{self, GenerateOptions};
use headmotion_cli::{assets, Error};

const USAGE: &str = "\
headmotion: endless natural head motion from one still face (SUHMo, 68 landmarks, 25 fps)

usage: headmotion <command> [options]

commands:
  generate   run a model on a face and write the frames (.npy, .json, .csv, .png strip, .gif)
  info       print a model's metadata (kind, variant, sizes, training provenance)
  list       list the shipped models and reference faces
  render     draw frames of an .npy (T,68,2) or (K,T,68,2) as a .png strip or .gif
  bench      run the generator's step-time benchmarks
  help       print this help, or `help <command>` for one command

run `headmotion <command> --help` for the options of a command.
exit codes: 0 ok, 1 a file or model failed, 2 bad arguments.";

const GENERATE_USAGE: &str = "\
usage: headmotion generate [options] --out PATH

Runs the model on the reference face and writes the N generated frames per character (the 1/25 s
steps after the face itself, which is frame 0 and not written), in the face's own coordinates
(pixels if the face was given in pixels). The output format follows the extension of
PATH: .npy (float32 (N,68,2), or (K,N,68,2) with --characters K > 1), .json, .csv, .png (a strip of
frames of the first character) or .gif (25 fps, characters in a grid).

options:
  --model M          model file (.safetensors) or the name of a shipped model
                     (default: the default shipped model; see `headmotion list`)
  --face F           reference face: a .json (68 [x,y] or {\"points\": [...]}), a .npy (68,2), a
                     landmark .npz of the shared data format, the name of a shipped face, or `mean`
                     (default: the first shipped face)
  --face-frame K     frame of an .npz / (T,68,2) .npy to use as the face (default: the first frame
                     with a face)
  --seed S           random seed of the augmentation noise (default 0)
  --frames N         frames to generate per character, 25 per second (default 250)
  --characters K     independent characters, seeds S, S+1, ... (1 to 256, default 1)
  --flip-prob P      probability that the partner is the mirrored face (0 to 1, default 0.5)
  --rescale-min R    smallest partner rescale factor (0.1 to 1, default 0.8)
  --translate T      fraction of the free room used by the partner's offset (0 to 1, default 1)
  --init-vel V       initial velocity magnitude, model units per frame (0 to 0.05, default 0.01)
  --out PATH         output file (required)
  -h, --help         print this help";

const INFO_USAGE: &str = "\
usage: headmotion info [M]

Prints the metadata of model M (a .safetensors file or the name of a shipped model; default: the
default shipped model): kind, variant, ablation, sizes, parameter count, training provenance.

options:
  -h, --help   print this help";

const RENDER_USAGE: &str = "\
usage: headmotion render --frames IN.npy --out PATH

Draws landmark frames that were made elsewhere (for example the frames of a long stream picked at
chosen times) with the project's renderer. IN.npy holds float32 or float64 frames shaped (T,68,2)
(one character) or (K,T,68,2); .png writes a strip of every frame of the first character (at most
16, longer inputs are subsampled evenly), .gif an animation at 25 fps (characters in a grid). The
view is framed on the first frame, as `generate` does.

options:
  --frames IN.npy    the frames to draw (required)
  --out PATH         output .png or .gif (required)
  -h, --help         print this help";

const LIST_USAGE: &str = "\
usage: headmotion list

Lists the models found in assets/models (or the test models of tests/fixtures when none are
shipped) and the reference faces of assets/faces, with their paths.

options:
  -h, --help   print this help";

/// Why the tool stops.
enum Failure {
    /// Bad command line: exit code 2.
    Usage(String),
    /// A file, model or output failed: exit code 1.
    Failed(String),
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        Failure::Failed(e.to_string())
    }
}

fn main() -> ExitCode {
    let mut args = Vec::new();
    for a in std::env::args_os().skip(1) {
        match a.into_string() {
            Ok(s) => args.push(s),
            Err(a) => {
                eprintln!("error: argument {a:?} is not valid UTF-8; rename the file or pass another path");
                return ExitCode::from(2);
            }
        }
    }
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(2)
        }
        Err(Failure::Failed(msg)) => {
            eprintln!("error: {msg}");
            ExitCode::from(1)
        }
    }
}

fn run(args: &[String]) -> Result<(), Failure> {
    let Some((cmd, rest)) = args.split_first() else {
        println!("{USAGE}");
        return Err(Failure::Usage(
            "no command given; see the usage above".into(),
        ));
    };
    match cmd.as_str() {
        "-h" | "--help" | "help" => {
            match rest.first().map(String::as_str) {
                Some("generate") => println!("{GENERATE_USAGE}"),
                Some("info") => println!("{INFO_USAGE}"),
                Some("list") => println!("{LIST_USAGE}"),
                Some("render") => println!("{RENDER_USAGE}"),
                Some("bench") => println!("{}", headmotion_cli::bench::USAGE),
                _ => println!("{USAGE}"),
            }
            Ok(())
        }
        "-V" | "--version" => {
            println!("headmotion {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        "generate" => cmd_generate(rest),
        "info" => cmd_info(rest),
        "list" => cmd_list(rest),
        "render" => cmd_render(rest),
        "bench" => headmotion_cli::bench::run_cli(rest).map_err(|e| match e {
            headmotion_cli::bench::BenchFailure::Usage(m) => Failure::Usage(m),
            headmotion_cli::bench::BenchFailure::Failed(m) => Failure::Failed(m),
        }),
        other => Err(Failure::Usage(format!(
            "unknown command `{other}`; the commands are generate, info, list, render, bench (see `headmotion --help`)"
        ))),
    }
}

fn wants_help(args: &[String]) -> bool {
    args.iter().any(|a| a == "-h" || a == "--help")
}

/// Parsed `--name value` pairs, in command-line order.
type Options = Vec<(String, String)>;

/// Split `--name value` / `--name=value` options; positional arguments are returned apart.
fn parse_options(
    cmd: &str,
    args: &[String],
    known: &[&str],
) -> Result<(Options, Vec<String>), Failure> {
    let mut opts = Vec::new();
    let mut positional = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if let Some(body) = a.strip_prefix("--") {
            let (name, inline) = match body.split_once('=') {
                Some((n, v)) => (n, Some(v.to_string())),
                None => (body, None),
            };
            if !known.contains(&name) {
                return Err(Failure::Usage(format!(
                    "unknown option `--{name}` for `{cmd}`; see `headmotion {cmd} --help`"
                )));
            }
            let value = match inline {
                Some(v) => v,
                None => it.next().cloned().ok_or_else(|| {
                    Failure::Usage(format!(
                        "option `--{name}` needs a value; see `headmotion {cmd} --help`"
                    ))
                })?,
            };
            if opts.iter().any(|(n, _): &(String, String)| n == name) {
                return Err(Failure::Usage(format!("option `--{name}` is given twice")));
            }
            opts.push((name.to_string(), value));
        } else if a.starts_with('-') && a.len() > 1 && a.parse::<f64>().is_err() {
            return Err(Failure::Usage(format!(
                "unknown option `{a}` for `{cmd}`; see `headmotion {cmd} --help`"
            )));
        } else {
            positional.push(a.clone());
        }
    }
    Ok((opts, positional))
}

fn get<'a>(opts: &'a [(String, String)], name: &str) -> Option<&'a str> {
    opts.iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v.as_str())
}

fn parse_int(
    opts: &[(String, String)],
    name: &str,
    default: u64,
    lo: u64,
    hi: u64,
) -> Result<u64, Failure> {
    let Some(text) = get(opts, name) else {
        return Ok(default);
    };
    let v: u64 = text.trim().parse().map_err(|_| {
        Failure::Usage(format!(
            "invalid value `{text}` for --{name}: expected a whole number from {lo} to {hi}"
        ))
    })?;
    if !(lo..=hi).contains(&v) {
        return Err(Failure::Usage(format!(
            "--{name} {v} is out of range: use {lo} to {hi}"
        )));
    }
    Ok(v)
}

fn parse_float(
    opts: &[(String, String)],
    name: &str,
    default: f32,
    lo: f32,
    hi: f32,
) -> Result<f32, Failure> {
    let Some(text) = get(opts, name) else {
        return Ok(default);
    };
    let v: f32 = text
        .trim()
        .parse()
        .ok()
        .filter(|v: &f32| v.is_finite())
        .ok_or_else(|| {
            Failure::Usage(format!(
                "invalid value `{text}` for --{name}: expected a number from {lo} to {hi}"
            ))
        })?;
    if !(lo..=hi).contains(&v) {
        return Err(Failure::Usage(format!(
            "--{name} {v} is out of range: use {lo} to {hi}"
        )));
    }
    Ok(v)
}

fn cmd_generate(args: &[String]) -> Result<(), Failure> {
    if wants_help(args) {
        println!("{GENERATE_USAGE}");
        return Ok(());
    }
    let known = [
        "model",
        "face",
        "face-frame",
        "seed",
        "frames",
        "characters",
        "flip-prob",
        "rescale-min",
        "translate",
        "init-vel",
        "out",
    ];
    let (opts, positional) = parse_options("generate", args, &known)?;
    if let Some(p) = positional.first() {
        return Err(Failure::Usage(format!(
            "unexpected argument `{p}`; options are given as `--name value` (see `headmotion generate --help`)"
        )));
    }
    let out = get(&opts, "out").map(PathBuf::from).ok_or_else(|| {
        Failure::Usage("missing --out PATH (.npy, .json, .csv, .png or .gif)".into())
    })?;
    headmotion_cli::export::Format::from_path(&out).map_err(|e| Failure::Usage(e.to_string()))?;
    let d = headmotion::NoiseSettings::default();
    let frames = parse_int(&opts, "frames", 250, 1, generate::MAX_FRAMES as u64)? as usize;
    let characters =
        parse_int(&opts, "characters", 1, 1, generate::MAX_CHARACTERS as u64)? as usize;
    if frames * characters > generate::MAX_TOTAL_FRAMES {
        return Err(Failure::Usage(format!(
            "--frames {frames} x --characters {characters} is more than {} frames in all; ask for fewer",
            generate::MAX_TOTAL_FRAMES
        )));
    }
    let face_frame = match get(&opts, "face-frame") {
        Some(_) => Some(parse_int(&opts, "face-frame", 0, 0, u32::MAX as u64)? as usize),
        None => None,
    };
    let settings = headmotion::NoiseSettings {
        flip_prob: parse_float(&opts, "flip-prob", d.flip_prob, 0.0, 1.0)?,
        rescale_min: parse_float(&opts, "rescale-min", d.rescale_min, 0.1, 1.0)?,
        translate: parse_float(&opts, "translate", d.translate, 0.0, 1.0)?,
        init_vel: parse_float(&opts, "init-vel", d.init_vel, 0.0, 0.05)?,
    };
    let options = GenerateOptions {
        model: get(&opts, "model").map(str::to_string),
        face: get(&opts, "face").map(str::to_string),
        face_frame,
        seed: parse_int(&opts, "seed", 0, 0, u64::MAX)?,
        frames,
        characters,
        settings,
    };
    let summary = generate::generate_to_file(&options, &out)?;
    eprintln!("{summary}");
    Ok(())
}

fn cmd_render(args: &[String]) -> Result<(), Failure> {
    if wants_help(args) {
        println!("{RENDER_USAGE}");
        return Ok(());
    }
    let (opts, positional) = parse_options("render", args, &["frames", "out"])?;
    if let Some(p) = positional.first() {
        return Err(Failure::Usage(format!(
            "unexpected argument `{p}`; give the input as --frames IN.npy (see `headmotion render --help`)"
        )));
    }
    let input = get(&opts, "frames").map(PathBuf::from).ok_or_else(|| {
        Failure::Usage("missing --frames IN.npy (float32 (T,68,2) or (K,T,68,2))".into())
    })?;
    let out = get(&opts, "out").map(PathBuf::from).ok_or_else(|| {
        Failure::Usage("missing --out PATH (.png or .gif)".into())
    })?;
    match headmotion_cli::export::Format::from_path(&out).map_err(|e| Failure::Usage(e.to_string()))? {
        headmotion_cli::export::Format::Png | headmotion_cli::export::Format::Gif => {}
        _ => {
            return Err(Failure::Usage(format!(
                "render writes .png or .gif, not {}; use `generate` for .npy/.json/.csv",
                out.display()
            )))
        }
    }
    let bytes = std::fs::read(&input)
        .map_err(|e| Failure::Failed(format!("cannot read {}: {e}", input.display())))?;
    let arr = headmotion_cli::npy::parse(&bytes)
        .map_err(|r| Failure::Failed(format!("{}: {r}", input.display())))?;
    let (k, t) = match arr.shape.as_slice() {
        [t, 68, 2] => (1, *t),
        [k, t, 68, 2] => (*k, *t),
        other => {
            return Err(Failure::Failed(format!(
                "{}: expected frames shaped (T,68,2) or (K,T,68,2), found {other:?}",
                input.display()
            )))
        }
    };
    if k == 0 || t == 0 {
        return Err(Failure::Failed(format!("{}: no frames to draw", input.display())));
    }
    if arr.data.iter().any(|v| !v.is_finite()) {
        return Err(Failure::Failed(format!(
            "{}: the frames hold NaN/inf; drop those frames before drawing",
            input.display()
        )));
    }
    let streams: Vec<Vec<headmotion_cli::faces::Points>> = arr
        .data
        .chunks_exact(t * 136)
        .map(|c| {
            c.chunks_exact(136)
                .map(|f| {
                    let mut p = [[0.0f32; 2]; 68];
                    for (q, xy) in p.iter_mut().zip(f.chunks_exact(2)) {
                        *q = [xy[0], xy[1]];
                    }
                    p
                })
                .collect()
        })
        .collect();
    headmotion_cli::export::write_streams(&out, &streams)?;
    eprintln!("wrote {} ({k} character(s) x {t} frames)", out.display());
    Ok(())
}

fn cmd_info(args: &[String]) -> Result<(), Failure> {
    if wants_help(args) {
        println!("{INFO_USAGE}");
        return Ok(());
    }
    let (_, positional) = parse_options("info", args, &[])?;
    if positional.len() > 1 {
        return Err(Failure::Usage(
            "`info` takes one model; see `headmotion info --help`".into(),
        ));
    }
    let path = generate::resolve_model(positional.first().map(String::as_str))?;
    println!("{}", generate::model_info(&path)?);
    Ok(())
}

fn cmd_list(args: &[String]) -> Result<(), Failure> {
    if wants_help(args) {
        println!("{LIST_USAGE}");
        return Ok(());
    }
    let (_, positional) = parse_options("list", args, &[])?;
    if let Some(p) = positional.first() {
        return Err(Failure::Usage(format!(
            "unexpected argument `{p}`; `list` takes no arguments"
        )));
    }
    let root = assets::find_root().ok_or(Error::NoAssets)?;
    let catalog = assets::list_models(&root)?;
    println!("models ({}):", root.display());
    for (i, m) in catalog.models.iter().enumerate() {
        let tag = if i == 0 { "  (default)" } else { "" };
        println!("  {:<28} {}{tag}", m.name, m.path.display());
    }
    if let Some(note) = &catalog.note {
        println!("  note: {note}");
    }
    println!("faces:");
    for f in assets::list_faces(Some(&root)) {
        let place = match &f.source {
            assets::FaceSource::File(p) => p.display().to_string(),
            assets::FaceSource::BuiltinMean => "built in (`--face mean`)".into(),
        };
        println!("  {:<28} {place}", f.name);
    }
    Ok(())
}
