//! What a smaller KV cache does to the shipped SUHMo-Transformer's motion:
//! `cargo run --release --example kv_storage_drift -p headmotion -- [--characters 64] [--minutes 10]
//! [--out reports/bench/kv_storage.md]`.
//!
//! Streams the same characters (bundled faces, seeds `0 ..`) with the KV cache in f32, f16 and i8
//! ([`headmotion::KvStorage`]), and a second f32 crowd with other seeds as the yardstick of "a different
//! stream". Reports, in % of each face's inter-ocular distance (IOD, outer eye corners at frame 0):
//!
//! - **divergence**: the mean landmark distance from the f32 stream of the same character at 1 s, 10 s,
//!   1 min and the end; the other-seeds row is the distance between unrelated streams;
//! - **statistics** over the whole run, averaged over characters: mean landmark speed per frame, the
//!   spread (std over time) of the face centre in x and y, of log scale and of the mouth opening. The
//!   other-seeds row shows how much these move between two samples of the same model; a cache whose
//!   row differs from f32's by less than that changes the motion by less than re-drawing it does.
//!
//! Prints a markdown table and writes it to `--out`; asserts nothing.

use headmotion::{bundled, landmarks, CharacterSpec, Crowd, Face, KvStorage, Model};

/// Frames per second ([`landmarks::FPS`]), counted in frames.
const FPS: usize = landmarks::FPS as usize;

/// Per-character running statistics of a stream.
#[derive(Clone, Default)]
struct Stats {
    n: f64,
    speed: f64,
    cx: (f64, f64),
    cy: (f64, f64),
    scale: (f64, f64),
    mouth: (f64, f64),
}

fn add(m: &mut (f64, f64), v: f64) {
    m.0 += v;
    m.1 += v * v;
}

fn std(m: (f64, f64), n: f64) -> f64 {
    (m.1 / n - (m.0 / n).powi(2)).max(0.0).sqrt()
}

fn iod(p: &[[f32; 2]; 68]) -> f64 {
    let (a, b) = (p[36], p[45]);
    (((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)) as f64).sqrt()
}

impl Stats {
    fn push(&mut self, p: &[[f32; 2]; 68], prev: &[[f32; 2]; 68], iod0: f64) {
        let dist = |a: [f32; 2], b: [f32; 2]| {
            (((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)) as f64).sqrt()
        };
        self.n += 1.0;
        self.speed += p.iter().zip(prev).map(|(a, b)| dist(*a, *b)).sum::<f64>() / 68.0 / iod0;
        let (sx, sy) = p
            .iter()
            .fold((0.0, 0.0), |s, q| (s.0 + q[0] as f64, s.1 + q[1] as f64));
        add(&mut self.cx, sx / 68.0 / iod0);
        add(&mut self.cy, sy / 68.0 / iod0);
        add(&mut self.scale, (iod(p) / iod0).ln());
        add(&mut self.mouth, dist(p[62], p[66]) / iod0);
    }

    /// speed, centre x spread, centre y spread, log-scale spread, mouth spread (% IOD; log scale in %).
    fn row(&self) -> [f64; 5] {
        let n = self.n;
        [
            100.0 * self.speed / n,
            100.0 * std(self.cx, n),
            100.0 * std(self.cy, n),
            100.0 * std(self.scale, n),
            100.0 * std(self.mouth, n),
        ]
    }
}

fn arg(name: &str, default: &str) -> String {
    let a: Vec<String> = std::env::args().collect();
    a.iter()
        .position(|x| x == name)
        .and_then(|i| a.get(i + 1).cloned())
        .unwrap_or_else(|| default.to_string())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let chars: usize = arg("--characters", "64").parse()?;
    let minutes: f64 = arg("--minutes", "10").parse()?;
    let out = arg("--out", "reports/bench/kv_storage.md");
    let frames = (minutes * 60.0 * FPS as f64) as usize;
    if chars == 0 || frames < 60 * FPS {
        return Err("--characters must be positive and --minutes at least 1".into());
    }
    let model = Model::bundled_named("suhmo-transformer")?;
    let faces: Vec<Face> = bundled::face_names()
        .iter()
        .map(|n| Face::bundled(n))
        .collect::<Result<_, _>>()?;
    let specs = |seed0: u64| -> Vec<CharacterSpec> {
        (0..chars)
            .map(|i| CharacterSpec::new(faces[i % faces.len()].clone(), seed0 + i as u64))
            .collect()
    };
    let runs: Vec<(&str, KvStorage, u64)> = vec![
        ("f32 (shipped default)", KvStorage::F32, 0),
        ("f16", KvStorage::F16, 0),
        ("i8", KvStorage::I8, 0),
        ("f32, other seeds", KvStorage::F32, 1_000_000),
    ];
    let mut crowds: Vec<Crowd> = runs
        .iter()
        .map(|&(_, kv, seed0)| Crowd::new(model.with_kv_storage(kv), specs(seed0)))
        .collect::<Result<_, _>>()?;
    let iod0: Vec<f64> = (0..chars).map(|i| iod(crowds[0].frame(i))).collect();
    let checkpoints = [FPS, 10 * FPS, 60 * FPS, frames];
    let mut div = vec![vec![0.0f64; checkpoints.len()]; runs.len()];
    let mut stats = vec![vec![Stats::default(); chars]; runs.len()];
    let mut prev: Vec<Vec<[[f32; 2]; 68]>> = crowds
        .iter()
        .map(|c| (0..chars).map(|i| *c.frame(i)).collect())
        .collect();
    for t in 1..=frames {
        for (r, c) in crowds.iter_mut().enumerate() {
            c.step();
            for i in 0..chars {
                let p = *c.frame(i);
                stats[r][i].push(&p, &prev[r][i], iod0[i]);
                prev[r][i] = p;
            }
        }
        for k in (0..checkpoints.len()).filter(|&k| checkpoints[k] == t) {
            for r in 0..runs.len() {
                let mut s = 0.0;
                for (i, &iod) in iod0.iter().enumerate() {
                    let (a, b) = (crowds[0].frame(i), crowds[r].frame(i));
                    let d: f64 = a
                        .iter()
                        .zip(b)
                        .map(|(p, q)| {
                            (((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)) as f64).sqrt()
                        })
                        .sum();
                    s += d / 68.0 / iod;
                }
                div[r][k] = 100.0 * s / chars as f64;
            }
        }
        if t % (60 * FPS) == 0 {
            eprintln!("{} of {minutes} min", t / (60 * FPS));
        }
    }
    let mut md = String::new();
    md.push_str("# KV-cache storage and the shipped Transformer's motion\n\n");
    md.push_str(&format!(
        "Command: `cargo run --release --example kv_storage_drift -p headmotion -- --characters {chars} --minutes {minutes}`. \
         {chars} characters (the bundled faces in turn, seeds 0..{chars}), {frames} frames ({minutes} min at 25 fps) per storage; \
         all numbers in % of each face's inter-ocular distance (IOD) and averaged over characters.\n\n"
    ));
    md.push_str(
        "## Divergence from the f32 stream of the same character (mean landmark distance)\n\n",
    );
    md.push_str("| cache | 1 s | 10 s | 1 min | end |\n|---|---:|---:|---:|---:|\n");
    for (r, run) in runs.iter().enumerate().skip(1) {
        md.push_str(&format!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            run.0, div[r][0], div[r][1], div[r][2], div[r][3]
        ));
    }
    md.push_str("\nThe last row is the distance between unrelated streams of the same faces: once a row reaches it, the stream is a different sample of the model (an autoregressive sampler amplifies any change), which is expected; what matters is whether the motion keeps its statistics.\n\n");
    md.push_str("## Motion statistics over the whole run\n\n");
    md.push_str("| cache | speed / frame | centre x spread | centre y spread | log-scale spread | mouth spread |\n|---|---:|---:|---:|---:|---:|\n");
    let rows: Vec<[f64; 5]> = stats
        .iter()
        .map(|per| {
            let mut m = [0.0; 5];
            for s in per {
                for (a, v) in m.iter_mut().zip(s.row()) {
                    *a += v / chars as f64;
                }
            }
            m
        })
        .collect();
    for (r, run) in runs.iter().enumerate() {
        let v = rows[r];
        md.push_str(&format!(
            "| {} | {:.3} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            run.0, v[0], v[1], v[2], v[3], v[4]
        ));
    }
    let gap = |r: usize| -> f64 {
        (0..5)
            .map(|k| (rows[r][k] - rows[0][k]).abs() / rows[0][k].abs().max(1e-9))
            .fold(0.0, f64::max)
    };
    md.push_str(&format!(
        "\nLargest relative change of a statistic from f32: f16 {:.1}%, i8 {:.1}%; between two samples of f32 (other seeds) {:.1}%.\n",
        100.0 * gap(1),
        100.0 * gap(2),
        100.0 * gap(3)
    ));
    print!("{md}");
    if let Some(dir) = std::path::Path::new(&out).parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&out, md)?;
    eprintln!("wrote {out}");
    Ok(())
}
