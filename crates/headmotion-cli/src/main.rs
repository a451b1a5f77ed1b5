//! `headmotion`: generate head motion from a still face on the command line.
//!
//! ```text
//! headmotion [--assets DIR] generate [--model M] [--face F] [--seed S] [--frames N] --out PATH ...
//! headmotion [--assets DIR] info [M] [--json]
//! headmotion [--assets DIR] list
//! headmotion render --input IN.npy --out OUT.png|gif
//! headmotion [--assets DIR] bench [...]
//! headmotion completions SHELL
//! ```
//! The arguments are parsed by clap (derive); run `headmotion <command> --help` for each command's
//! options. Exit codes: 0 success, 1 a failure reading or writing files or loading a model, 2 bad
//! command-line arguments. Long `generate` and `render` runs draw a progress line on stderr when it is
//! a terminal ([`headmotion_cli::progress`]).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{CommandFactory, Parser, Subcommand};

use headmotion_cli::bench::BenchArgs;
use headmotion_cli::generate::{self, GenerateOptions};
use headmotion_cli::progress::Progress;
use headmotion_cli::{assets, Error};

/// headmotion: endless natural head motion from one still face (SUHMo, 68 landmarks, 25 fps)
#[derive(Parser, Debug)]
#[command(
    name = "headmotion",
    version,
    arg_required_else_help = true,
    after_help = "exit codes: 0 ok, 1 a file or model failed, 2 bad arguments."
)]
struct Cli {
    /// Folder of the shipped models and faces: a project folder holding assets/models, or that
    /// assets/ folder itself (default: $HEADMOTION_ASSETS, else the nearest ancestor of the current
    /// dir or of the executable that holds assets/models, else the source tree)
    #[arg(long, global = true, value_name = "DIR")]
    assets: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a model on a face and write the frames (.npy, .json, .csv, .png strip, .gif)
    ///
    /// Runs the model on the reference face and writes the N generated frames per character (the
    /// 1/25 s steps after the face itself, which is frame 0 and not written), in the face's own
    /// coordinates (pixels if the face was given in pixels). The output format follows the extension
    /// of PATH: .npy (float32 (N,68,2), or (K,N,68,2) with --characters K > 1), .json, .csv, .png (a
    /// strip of frames of the first character) or .gif (25 fps, characters in a grid).
    #[command(after_help = GENERATE_EXAMPLES)]
    Generate(GenerateArgs),
    /// Describe a model: kind, sizes, state, slow layer, activity, latent, licence
    ///
    /// Prints a short summary for a person; --json prints everything the file says (state bounds,
    /// config, training provenance) as one JSON object on stdout.
    #[command(after_help = INFO_EXAMPLES)]
    Info {
        /// Model file (.safetensors) or the name of a shipped model (default: the shipped default, marked in `headmotion list`)
        #[arg(value_name = "M")]
        model: Option<String>,
        /// Print the full metadata as JSON instead of the summary
        #[arg(long)]
        json: bool,
    },
    /// List the shipped models and reference faces
    #[command(after_help = LIST_EXAMPLES)]
    List,
    /// Draw frames of an .npy (T,68,2) or (K,T,68,2) as a .png strip or .gif
    ///
    /// Draws landmark frames that were made elsewhere (for example the frames of a long stream picked at
    /// chosen times) with the project's renderer. .png writes a strip of every frame of the first
    /// character (at most 16, longer inputs are subsampled evenly), .gif an animation at 25 fps
    /// (characters in a grid). The view is framed on the first frame, as `generate` does.
    #[command(after_help = RENDER_EXAMPLES)]
    Render {
        /// The frames to draw: float32 or float64 .npy shaped (T,68,2) or (K,T,68,2)
        // `--frames` is the old name, kept (hidden) so scripts keep working
        #[arg(long = "input", alias = "frames", value_name = "IN.npy")]
        input: PathBuf,
        /// Output .png or .gif
        #[arg(long = "out", value_name = "PATH")]
        out: PathBuf,
        /// Drawing style: lines, filled, portrait or debug
        #[arg(long, value_name = "STYLE", default_value = "lines", value_parser = style_name)]
        style: String,
    },
    /// Run the generator's step-time benchmarks
    #[command(after_help = BENCH_EXAMPLES)]
    Bench(BenchArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell) to stdout
    #[command(after_help = COMPLETIONS_EXAMPLES)]
    Completions {
        /// The shell
        shell: clap_complete::Shell,
    },
}

const GENERATE_EXAMPLES: &str = "\
Examples:
  headmotion generate --frames 250 --out clip.npy
  headmotion generate --face assets/faces/face1.json --characters 16 --frames 100 --out crowd.gif
  headmotion generate --model suhmo-transformer --style portrait --seed 7 --out face.gif";

const INFO_EXAMPLES: &str = "\
Examples:
  headmotion info
  headmotion info suhmo-transformer
  headmotion info assets/models/suhmo-rnn.safetensors --json > suhmo-rnn.json";

const LIST_EXAMPLES: &str = "\
Examples:
  headmotion list
  headmotion --assets path/to/assets list";

const RENDER_EXAMPLES: &str = "\
Examples:
  headmotion render --input frames.npy --out strip.png
  headmotion render --input crowd.npy --style portrait --out crowd.gif";

const BENCH_EXAMPLES: &str = "\
Examples:
  headmotion bench --quick
  headmotion bench --model suhmo-rnn --characters 1,16,256";

const COMPLETIONS_EXAMPLES: &str = "\
Examples:
  headmotion completions bash > headmotion.bash
  headmotion completions zsh > _headmotion";

/// Options of `generate`.
#[derive(clap::Args, Debug)]
struct GenerateArgs {
    /// Model file (.safetensors) or the name of a shipped model (default: the default shipped
    /// model; see `headmotion list`)
    #[arg(long, allow_negative_numbers = true, value_name = "M")]
    model: Option<String>,
    /// Reference face: a .json (68 [x,y] or {"points": [...]}), a .npy (68,2), a landmark .npz of the
    /// shared data format, the name of a shipped face (`headmotion list`), or `mean`, the average face
    /// (default: `mean`)
    #[arg(long, allow_negative_numbers = true, value_name = "F")]
    face: Option<String>,
    /// Frame of an .npz / (T,68,2) .npy to use as the face (default: the first frame with a face)
    #[arg(long, allow_negative_numbers = true, value_name = "K", value_parser = clap::value_parser!(u32))]
    face_frame: Option<u32>,
    /// Random seed of the augmentation noise
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 0
    )]
    seed: u64,
    /// Frames to generate per character, 25 per second
    #[arg(long, allow_negative_numbers = true, value_name = "N", default_value_t = 250,
          value_parser = clap::value_parser!(u64).range(1..=generate::MAX_FRAMES as u64))]
    frames: u64,
    /// Independent characters, seeds S, S+1, ...
    #[arg(long, allow_negative_numbers = true, value_name = "K", default_value_t = 1,
          value_parser = clap::value_parser!(u64).range(1..=generate::MAX_CHARACTERS as u64))]
    characters: u64,
    /// Probability that the partner is the mirrored face (0 to 1)
    #[arg(long, allow_negative_numbers = true, value_name = "P", default_value_t = headmotion::NoiseSettings::default().flip_prob,
          value_parser = range_f32(0.0, 1.0))]
    flip_prob: f32,
    /// Smallest partner rescale factor (0.1 to 1)
    #[arg(long, allow_negative_numbers = true, value_name = "R", default_value_t = headmotion::NoiseSettings::default().rescale_min,
          value_parser = range_f32(0.1, 1.0))]
    rescale_min: f32,
    /// Fraction of the free room used by the partner's offset (0 to 1)
    #[arg(long, allow_negative_numbers = true, value_name = "T", default_value_t = headmotion::NoiseSettings::default().translate,
          value_parser = range_f32(0.0, 1.0))]
    translate: f32,
    /// Initial velocity magnitude, model units per frame (0 to 0.05)
    #[arg(long, allow_negative_numbers = true, value_name = "V", default_value_t = headmotion::NoiseSettings::default().init_vel,
          value_parser = range_f32(0.0, 0.05))]
    init_vel: f32,
    /// Amplitude of a latent model's head-speed latent input (0 to 4; 1 = as trained, 0 = none;
    /// models without a latent ignore it)
    #[arg(long, allow_negative_numbers = true, value_name = "A", default_value_t = headmotion::NoiseSettings::default().latent,
          value_parser = range_f32(0.0, 4.0))]
    latent: f32,
    /// Amplitude of the slow sway layer (0 = off, 1 = as trained, up to 4); models without one
    /// ignore it
    #[arg(long, allow_negative_numbers = true, value_name = "A", default_value_t = headmotion::NoiseSettings::default().slow,
          value_parser = range_f32(0.0, 4.0))]
    slow: f32,
    /// Amplitude of the activity envelope, SPEC 9.9: 1 as shipped, 0 off (up to 4); models without
    /// one ignore it
    #[arg(long, allow_negative_numbers = true, value_name = "A", default_value_t = headmotion::NoiseSettings::default().activity,
          value_parser = range_f32(0.0, 4.0))]
    activity: f32,
    /// Read the expression modes from this share of the face's own (0 to 1; 0.5 keeps unusual faces
    /// themselves). Absent = the model's own mode origin, the one it was trained with (0 for a model
    /// without one, see `headmotion info`); landmark models ignore it
    #[arg(long, allow_negative_numbers = true, value_name = "M", value_parser = range_f32(0.0, 1.0))]
    mode_origin: Option<f32>,
    /// Output file: .npy, .json, .csv, .png or .gif
    #[arg(long, allow_negative_numbers = true, value_name = "PATH", value_parser = output_path)]
    out: PathBuf,
    /// Drawing style of .png and .gif output: lines, filled, portrait (a filled face: skin, eyes
    /// with irises, brows, lips) or debug
    #[arg(long, value_name = "STYLE", default_value = "lines", value_parser = style_name)]
    style: String,
    /// KV cache of a Transformer: f32 (default, PyTorch parity), f16 or i8 (smaller and faster for big
    /// crowds; frames move by the rounding, see `Model::with_kv_storage`); RNNs ignore it
    #[arg(long, value_name = "KV", default_value = "f32", value_parser = ["f32", "f16", "i8"])]
    kv: String,
}

/// A clap value parser for `--style`.
fn style_name(s: &str) -> Result<String, String> {
    headmotion_render::Style::named(s).map(|_| s.to_string())
}

/// A clap value parser for a finite f32 in `lo..=hi`.
fn range_f32(lo: f32, hi: f32) -> impl Fn(&str) -> Result<f32, String> + Clone {
    move |s: &str| {
        let v: f32 = s
            .trim()
            .parse()
            .ok()
            .filter(|v: &f32| v.is_finite())
            .ok_or_else(|| format!("expected a number from {lo} to {hi}"))?;
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("{v} is out of range: use {lo} to {hi}"))
        }
    }
}

/// An output path whose extension names a format this tool writes.
fn output_path(s: &str) -> Result<PathBuf, String> {
    let p = PathBuf::from(s);
    headmotion_cli::export::Format::from_path(&p).map_err(|e| e.to_string())?;
    Ok(p)
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // help and version go to stdout with exit code 0; argument errors to stderr with 2
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(2)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match run(cli) {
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

/// Why the tool stops after the arguments parsed.
enum Failure {
    /// Arguments that parse but cannot be used together: exit code 2.
    Usage(String),
    /// A file, model or output failed: exit code 1.
    Failed(String),
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        Failure::Failed(e.to_string())
    }
}

fn run(cli: Cli) -> Result<(), Failure> {
    let explicit = cli.assets.as_deref();
    match cli.command {
        Command::Generate(a) => cmd_generate(a, explicit.map(PathBuf::from)),
        Command::Info { model, json } => {
            let path = generate::resolve_model_in(model.as_deref(), explicit)?;
            if json {
                let v = generate::model_info_json(&path)?;
                // serialising a Value cannot fail
                print_out(&serde_json::to_string_pretty(&v).unwrap_or_default())
            } else {
                print_out(&generate::model_info(&path)?)
            }
        }
        Command::List => cmd_list(explicit),
        Command::Render { input, out, style } => cmd_render(input, out, &style),
        Command::Bench(a) => headmotion_cli::bench::run(&a, explicit).map_err(|e| match e {
            headmotion_cli::bench::BenchFailure::Usage(m) => Failure::Usage(m),
            headmotion_cli::bench::BenchFailure::Failed(m) => Failure::Failed(m),
        }),
        Command::Completions { shell } => {
            let mut cmd = Cli::command();
            clap_complete::generate(shell, &mut cmd, "headmotion", &mut std::io::stdout());
            Ok(())
        }
    }
}

fn cmd_generate(a: GenerateArgs, assets: Option<PathBuf>) -> Result<(), Failure> {
    let (frames, characters) = (a.frames as usize, a.characters as usize);
    if frames * characters > generate::MAX_TOTAL_FRAMES {
        return Err(Failure::Usage(format!(
            "--frames {frames} x --characters {characters} is more than {} frames in all; ask for fewer",
            generate::MAX_TOTAL_FRAMES
        )));
    }
    let options = GenerateOptions {
        model: a.model,
        face: a.face,
        face_frame: a.face_frame.map(|k| k as usize),
        seed: a.seed,
        frames,
        characters,
        settings: headmotion::NoiseSettings {
            flip_prob: a.flip_prob,
            rescale_min: a.rescale_min,
            translate: a.translate,
            init_vel: a.init_vel,
            latent: a.latent,
            slow: a.slow,
            activity: a.activity,
            mode_origin: a.mode_origin,
        },
        assets,
        style: headmotion_render::Style::named(&a.style).map_err(Failure::Usage)?,
        // clap admits only the names KvStorage::parse knows
        kv: headmotion::KvStorage::parse(&a.kv).unwrap_or_default(),
    };
    let mut progress = Progress::on_stderr("generate", (frames * characters) as u64);
    let done = generate::generate_to_file_with_progress(&options, &a.out, &mut |n| progress.add(n));
    progress.finish();
    let done = done?;
    eprintln!("{}", done.summary);
    match done.unstable() {
        Some(e) => Err(e.into()),
        None => Ok(()),
    }
}

fn cmd_list(explicit: Option<&std::path::Path>) -> Result<(), Failure> {
    use std::fmt::Write as _;
    let root = assets::find_root_with(explicit)?.ok_or(Error::NoAssets)?;
    let catalog = assets::list_models(&root)?;
    let mut text = format!("models ({}):\n", root.display());
    for (i, m) in catalog.models.iter().enumerate() {
        let tag = if i == 0 { "  (default)" } else { "" };
        let _ = writeln!(text, "  {:<28} {}{tag}", m.name, m.path.display());
    }
    if let Some(note) = &catalog.note {
        let _ = writeln!(text, "  note: {note}");
    }
    text.push_str("faces:\n");
    for (i, f) in assets::list_faces(Some(&root)).iter().enumerate() {
        let place = match &f.source {
            assets::FaceSource::File(p) => p.display().to_string(),
            assets::FaceSource::BuiltinMean => "built in (`--face mean`)".into(),
        };
        let tag = if i == 0 { "  (default)" } else { "" };
        let _ = writeln!(text, "  {:<28} {place}{tag}", f.name);
    }
    print_out(text.trim_end())
}

/// Prints `text` and a newline on stdout; a closed pipe (`headmotion info --json | head`) ends the
/// output quietly instead of panicking.
fn print_out(text: &str) -> Result<(), Failure> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(Failure::Failed(format!("cannot write to stdout: {e}")))
        }
        _ => Ok(()),
    }
}

/// `render`: draw frames made elsewhere (an .npy of (T,68,2) or (K,T,68,2)) as a .png strip or a .gif.
fn cmd_render(input: PathBuf, out: PathBuf, style: &str) -> Result<(), Failure> {
    let style = headmotion_render::Style::named(style).map_err(Failure::Usage)?;
    match headmotion_cli::export::Format::from_path(&out)
        .map_err(|e| Failure::Usage(e.to_string()))?
    {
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
    let streams = headmotion_cli::render::frames_from_npy(&bytes)
        .map_err(|r| Failure::Failed(format!("{}: {r}", input.display())))?;
    let (k, t) = (streams.len(), streams[0].len());
    write_with_progress(&out, &streams, &style)?;
    eprintln!("wrote {} ({k} character(s) x {t} frames)", out.display());
    Ok(())
}

/// [`headmotion_cli::export::write_streams_styled`] through a [`StreamWriter`], counting the frames
/// on a progress line (a long `.gif` takes a while to draw).
///
/// [`StreamWriter`]: headmotion_cli::export::StreamWriter
fn write_with_progress(
    out: &std::path::Path,
    streams: &[Vec<headmotion_cli::faces::Points>],
    style: &headmotion_render::Style,
) -> Result<(), Error> {
    use headmotion_cli::export::{Order, StreamWriter};
    let (k, t) = (streams.len(), streams.first().map_or(0, Vec::len));
    let mut w = StreamWriter::create(out, k, t, style)?;
    let mut progress = Progress::on_stderr("render", (k * t) as u64);
    let result = (|| {
        match w.order() {
            Order::ByCharacter => {
                for f in streams.iter().flatten() {
                    w.push(f)?;
                    progress.add(1);
                }
            }
            Order::ByFrame => {
                for i in 0..t {
                    for s in streams {
                        w.push(&s[i])?;
                        progress.add(1);
                    }
                }
            }
        }
        w.finish()
    })();
    progress.finish();
    if result.is_err() {
        let _ = std::fs::remove_file(out); // created above, incomplete
    }
    result
}
