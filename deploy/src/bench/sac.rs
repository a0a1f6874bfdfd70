//! `armrl bench sac`: the learner's SAC update on a random batch already in memory (as
//! `learner/tests/golden/torch_sac_reference.py` measures PyTorch), with the update's arithmetic
//! counted from the network shapes and set against the FP32 peak measured in the same run.
//! Given `--torch PYTHON`, runs the PyTorch reference beside it and reports the ratio.

use super::{median, peak};
use anyhow::{Context, Result};
use armrl_learner::sac::{Batch, Sac, SacParams};
use armrl_policy::gemm::Kernel;
use armrl_policy::network::{ConvSpec, EncoderShape, PolicyShape};
use armrl_proto::FrameShape;
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The networks `armrl bench sac` times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SacTask {
    /// A state vector in, MLPs only.
    State,
    /// Images through a conv encoder, then the MLPs.
    Visual,
}

/// What `armrl bench sac` was asked: the defaults that depend on the task are filled in by
/// [`SacCliArgs::resolve`].
#[derive(Debug, Clone, clap::Args)]
pub struct SacCliArgs {
    /// `state` (the pusher's features) or `visual` (the torque reacher's images).
    #[arg(long, value_enum, default_value_t = SacTask::State)]
    pub task: SacTask,
    /// Transitions per update.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Threads of the tensor library.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Width of the two hidden layers [default: 256 state, 1024 visual].
    #[arg(long)]
    pub hidden: Option<usize>,
    /// State vector length (21: the pusher's simple features, the reacher's joints).
    #[arg(long, default_value_t = 21)]
    pub obs: usize,
    /// Action length [default: 6 state, 7 visual].
    #[arg(long)]
    pub act: Option<usize>,
    /// Image width (visual).
    #[arg(long, default_value_t = 160)]
    pub width: usize,
    /// Image height (visual).
    #[arg(long, default_value_t = 90)]
    pub height: usize,
    /// Frames stacked per observation (visual).
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// Filters per convolution (visual).
    #[arg(long, default_value_t = 32)]
    pub channels: usize,
    /// Strides of the convolutions, comma-separated (visual).
    #[arg(long, value_delimiter = ',', default_value = "2,2,2,1")]
    pub strides: Vec<usize>,
    /// One encoder shared by policy and critics, as armrl trains by default (the
    /// PyTorch reference has one each).
    #[arg(long)]
    pub shared_encoder: bool,
    /// Updates per timed repetition [default: 50 state, 2 visual].
    #[arg(long)]
    pub updates: Option<usize>,
    /// A Python interpreter with torch: runs the PyTorch reference in the same run.
    #[arg(long)]
    pub torch: Option<PathBuf>,
    /// With --torch: alternate this many armrl and PyTorch measurements, so that a
    /// shared machine's slow spells fall on both; the speed-up is the median of the
    /// rounds' ratios.
    #[arg(long, default_value_t = 1)]
    pub rounds: usize,
    /// The PyTorch reference script.
    #[arg(long, default_value = "learner/tests/golden/torch_sac_reference.py")]
    pub torch_script: PathBuf,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

impl SacCliArgs {
    /// The shapes to time: the task's defaults where none were given.
    pub fn resolve(&self) -> SacBenchArgs {
        let visual = self.task == SacTask::Visual;
        let pick = |state: usize, vis: usize| if visual { vis } else { state };
        SacBenchArgs {
            visual,
            batch: self.batch,
            threads: self.threads,
            hidden: self.hidden.unwrap_or(pick(256, 1024)),
            obs: self.obs,
            act: self.act.unwrap_or(pick(6, 7)),
            image: (self.width, self.height),
            frames: self.frames,
            conv: armrl_policy::network::ConvSpec {
                channels: self.channels,
                kernel: 3,
                strides: self.strides.clone(),
            },
            shared_encoder: self.shared_encoder,
            updates: self.updates.unwrap_or(pick(50, 2)),
            rounds: self.rounds,
            torch: self.torch.clone(),
            torch_script: self.torch_script.clone(),
            json: self.json,
        }
    }
}

/// Options of `armrl bench sac`.
#[derive(Debug, Clone)]
pub struct SacBenchArgs {
    /// `state` or `visual`.
    pub visual: bool,
    /// Transitions per update.
    pub batch: usize,
    /// Threads of the tensor library.
    pub threads: usize,
    /// Hidden width (two layers).
    pub hidden: usize,
    /// Observation (state vector) length.
    pub obs: usize,
    /// Action length.
    pub act: usize,
    /// Image width and height (visual).
    pub image: (usize, usize),
    /// Frames stacked per observation (visual).
    pub frames: usize,
    /// The encoder's layers (visual).
    pub conv: ConvSpec,
    /// One encoder shared by policy and critics (visual; the reference has two).
    pub shared_encoder: bool,
    /// Updates per timed repetition.
    pub updates: usize,
    /// Alternating armrl / PyTorch measurements (with `torch`).
    pub rounds: usize,
    /// A Python with torch, to run the reference beside.
    pub torch: Option<PathBuf>,
    /// The reference script.
    pub torch_script: PathBuf,
    /// Print JSON only.
    pub json: bool,
}

/// FLOPs of one SAC update's MLPs, counted as 2·B·in·out per linear layer forward and twice
/// that backward: target (policy + 2 target critics forward), critics (forward + backward),
/// policy (policy forward + backward, critics forward + input-gradient backward). `features`
/// is the MLPs' input before the action (state vector, plus image features).
pub fn update_flops(b: usize, features: usize, act: usize, hidden: &[usize]) -> f64 {
    let linear = |dims: &[usize]| -> f64 {
        dims.windows(2)
            .map(|w| 2.0 * b as f64 * w[0] as f64 * w[1] as f64)
            .sum()
    };
    let mut pi = vec![features];
    pi.extend_from_slice(hidden);
    pi.push(2 * act);
    let mut q = vec![features + act];
    q.extend_from_slice(hidden);
    q.push(1);
    let (f_pi, f_q) = (linear(&pi), linear(&q));
    let target = f_pi + 2.0 * f_q;
    let critics = 2.0 * 3.0 * f_q;
    let policy = 3.0 * f_pi + 2.0 * 2.0 * f_q;
    target + critics + policy
}

/// FLOPs of the image encoder in one update, 2·C_in·C_out·k²·H_out·W_out per convolution
/// and image, as [`Sac::update`] runs it: forward on s' for the policy and the target
/// critics, forward and backward on s for the critics and (own encoder) the policy. A
/// backward pass is twice its forward but for the first layer's input gradient, which
/// nothing needs.
pub fn encoder_flops(b: usize, shape: &EncoderShape, shared: bool) -> f64 {
    // The layer shapes the learner's convolutions run with.
    let layers: Vec<f64> = armrl_policy::conv::layers(
        shape.height,
        shape.width,
        shape.in_channels,
        shape.channels,
        shape.kernel,
        &shape.strides,
    )
    .iter()
    .map(|l| {
        let (h, w) = l.out();
        2.0 * b as f64 * (l.c_in * l.c_out * l.k * l.k * h * w) as f64
    })
    .collect();
    let forward: f64 = layers.iter().sum();
    let backward = 2.0 * forward - layers.first().copied().unwrap_or(0.0);
    let trained = if shared { 1.0 } else { 2.0 };
    (2.0 + trained) * forward + trained * backward
}

/// A random batch: obs, action, reward, discount (1), next obs.
fn random_batch(b: usize, obs: usize, act: usize) -> [Vec<f32>; 5] {
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    [v(b * obs), v(b * act), v(b), vec![1.0; b], v(b * obs)]
}

/// The SAC settings the update is timed with: the usual rates, the entropy target from the
/// action length.
fn sac_params(args: &SacBenchArgs) -> SacParams {
    SacParams {
        gamma: 0.99,
        tau: 0.005,
        actor_lr: 3e-4,
        critic_lr: 3e-4,
        alpha_lr: 3e-4,
        init_alpha: 1.0,
        target_entropy: -(args.act as f32),
        encoder_tau: 0.005,
        shared_encoder: args.shared_encoder,
    }
}

/// The networks to time: the state MLPs, behind an encoder of `frame` images when visual.
fn policy_shape(args: &SacBenchArgs, hidden: &[usize], frame: FrameShape) -> PolicyShape {
    PolicyShape {
        conv: args.visual.then(|| args.conv.clone()),
        frame: if args.visual { frame } else { FrameShape::NONE },
        frame_stack: args.frames,
        ..PolicyShape::state(args.obs, hidden, args.act)
    }
}

/// armrl's time per update: the median of 5 timed repetitions of `updates` updates, each on
/// a batch made by `batch`, in ms.
fn measure(sac: &mut Sac, updates: usize, batch: &impl Fn() -> Batch) -> f64 {
    let mut reps = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        for _ in 0..updates {
            sac.update(&batch());
        }
        reps.push(t0.elapsed().as_secs_f64() * 1e3 / updates as f64);
    }
    median(&mut reps)
}

/// Runs the PyTorch reference script with `python` on the same shapes (held to AVX2 unless
/// armrl runs its AVX-512 GEMM) and returns the JSON it printed last.
fn torch_reference(
    args: &SacBenchArgs,
    python: &Path,
    task: &str,
    gemm: Kernel,
) -> Result<serde_json::Value> {
    let mut cmd = std::process::Command::new(python);
    if gemm != Kernel::Avx512 {
        // PyTorch held to the same instructions: ATen's kernels and oneDNN's to AVX2.
        cmd.env("ATEN_CPU_CAPABILITY", "avx2")
            .env("ONEDNN_MAX_CPU_ISA", "AVX2");
    }
    cmd.arg(&args.torch_script)
        .args(["--task", task, "--threads", &args.threads.to_string()])
        .args([
            "--batch",
            &args.batch.to_string(),
            "--hidden",
            &args.hidden.to_string(),
        ])
        .args([
            "--obs",
            &args.obs.to_string(),
            "--act",
            &args.act.to_string(),
        ])
        .args(["--frames", &args.frames.to_string()])
        .args(["--width", &args.image.0.to_string()])
        .args(["--height", &args.image.1.to_string()]);
    super::reference_json(&mut cmd, "the PyTorch reference")
}

/// The timed rounds: in each, armrl's ms per update, then (with `--torch`) the PyTorch
/// reference's; both lists, and the reference's last report.
fn alternate(
    args: &SacBenchArgs,
    rounds: usize,
    task: &str,
    gemm: Kernel,
    sac: &mut Sac,
    batch: &impl Fn() -> Batch,
) -> Result<(Vec<f64>, Vec<f64>, Option<serde_json::Value>)> {
    let (mut ours, mut theirs, mut torch) = (Vec::new(), Vec::new(), None);
    for r in 0..rounds {
        if rounds > 1 {
            eprintln!("round {} of {rounds}", r + 1);
        }
        ours.push(measure(sac, args.updates, batch));
        if let Some(python) = &args.torch {
            let t = torch_reference(args, python, task, gemm)?;
            theirs.push(
                t["ms_per_update_median"]
                    .as_f64()
                    .context("the PyTorch reference gave no ms_per_update_median")?,
            );
            torch = Some(t);
        }
    }
    Ok((ours, theirs, torch))
}

/// The GEMM path the update ran on, for the report: what it is, its `ARMRL_GEMM` name, and
/// whether it was the CPU's best.
fn kernel_text(gemm: Kernel) -> String {
    format!(
        "{} ({}={}{})",
        gemm.describe(),
        armrl_policy::gemm::KERNEL_ENV,
        gemm.name(),
        if armrl_policy::gemm::requested().ok().flatten().is_some() {
            ""
        } else {
            ", the best this CPU runs"
        }
    )
}

/// The encoder's part of the report's first line (empty for the state task).
fn encoder_text(args: &SacBenchArgs) -> String {
    if args.visual {
        format!(
            ", {}x{}x{} image, encoder {}ch {}x{} strides {:?} ({})",
            args.image.0,
            args.image.1,
            3 * args.frames,
            args.conv.channels,
            args.conv.kernel,
            args.conv.kernel,
            args.conv.strides,
            if args.shared_encoder {
                "shared"
            } else {
                "policy and critics each"
            }
        )
    } else {
        String::new()
    }
}

/// What the benchmark measured, ready to report.
struct Figures {
    /// `state` or `visual`.
    task: &'static str,
    /// The two hidden widths.
    hidden: [usize; 2],
    /// Rounds timed.
    rounds: usize,
    /// armrl's ms per update, per round.
    ours: Vec<f64>,
    /// The PyTorch reference's ms per update, per round (with `--torch`).
    theirs: Vec<f64>,
    /// The reference's time over armrl's, per round.
    ratios: Vec<f64>,
    /// The reference's last report.
    torch: Option<serde_json::Value>,
    /// armrl's median ms per update.
    ms: f64,
    /// FLOPs of one update.
    flops: f64,
    /// GFLOP/s achieved.
    gflops: f64,
    /// The FP32 peak measured in the same run, GFLOP/s.
    peak: f64,
    /// The reference's median ms per update.
    torch_ms: Option<f64>,
    /// The median of the rounds' ratios.
    speedup: Option<f64>,
    /// The GEMM path, described.
    kernel: String,
}

impl Figures {
    /// The figures as one JSON object, with the shapes they were measured on.
    fn json(&self, args: &SacBenchArgs) -> serde_json::Value {
        serde_json::json!({
            "task": self.task,
            "batch": args.batch,
            "image": args.visual.then_some([args.image.0, args.image.1]),
            "frames": args.frames,
            "encoder": args.visual.then(|| serde_json::json!({
                "channels": args.conv.channels,
                "kernel": args.conv.kernel,
                "strides": args.conv.strides,
                "shared": args.shared_encoder,
            })),
            "threads": args.threads,
            "hidden": self.hidden,
            "obs": args.obs,
            "act": args.act,
            "ms_per_update_median": self.ms,
            "updates_per_s": 1e3 / self.ms,
            "gflop_per_update": self.flops / 1e9,
            "achieved_gflops": self.gflops,
            "fp32_peak_gflops": self.peak,
            "peak_simd": peak::simd_name(),
            "fraction_of_peak": self.gflops / self.peak,
            "gemm": self.kernel,
            "rounds": self.rounds,
            "ms_per_update_rounds": self.ours,
            "torch": self.torch,
            "torch_ms_per_update_rounds": self.theirs,
            "torch_ms_per_update_median": self.torch_ms,
            "speedup_vs_torch_rounds": self.ratios,
            "speedup_vs_torch": self.speedup,
        })
    }

    /// Prints the figures as lines of text.
    fn print(&self, args: &SacBenchArgs) {
        let (task, rounds, ms, gflops, peak) =
            (self.task, self.rounds, self.ms, self.gflops, self.peak);
        let kernel = &self.kernel;
        let encoder = encoder_text(args);
        println!(
            "armrl SAC update, {task} (obs {}, action {}, MLP {}-{}{encoder}, batch {}, {} thread(s)):",
            args.obs, args.act, args.hidden, args.hidden, args.batch, args.threads
        );
        println!(
            "  {ms:.3} ms per update (median of 5 × {}{}), {:.1} updates/s, on {kernel}",
            args.updates,
            if rounds > 1 {
                format!(", median of {rounds} rounds")
            } else {
                String::new()
            },
            1e3 / ms
        );
        println!(
            "  {:.3} GFLOP per update, {gflops:.1} GFLOP/s = {:.1}% of the {peak:.1} GFLOP/s FP32 peak ({} FMA) measured now",
            self.flops / 1e9,
            100.0 * gflops / peak,
            peak::simd_name()
        );
        match (self.torch_ms, self.speedup) {
            (Some(t), Some(x)) => println!(
                "  PyTorch reference: {t:.3} ms per update; armrl is {x:.2}× its speed{}",
                if rounds > 1 {
                    let r: Vec<String> = self.ratios.iter().map(|r| format!("{r:.2}")).collect();
                    format!(" (median of the rounds' {})", r.join(", "))
                } else {
                    String::new()
                }
            ),
            _ => println!(
                "  PyTorch beside it: armrl bench sac --task {task} --torch .venv/bin/python  (or run: python3 {} --task {task} --threads {} --batch {})",
                args.torch_script.display(),
                args.threads,
                args.batch
            ),
        }
    }
}

/// Runs the benchmark and prints its figures.
pub fn run(args: &SacBenchArgs) -> Result<()> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global()
        .context("cannot size the thread pool")?;
    anyhow::ensure!(
        args.frames >= 1 && args.batch >= 1 && args.updates >= 1,
        "--frames, --batch and --updates must be at least 1"
    );
    let hidden = [args.hidden, args.hidden];
    let params = sac_params(args);
    let frame = FrameShape {
        width: args.image.0,
        height: args.image.1,
        channels: 3,
    };
    let shape = policy_shape(args, &hidden, frame);
    let mut sac = Sac::new(params, &shape, 0)?;
    let [o, a, r, d, o2] = random_batch(args.batch, args.obs, args.act);
    let stack = shape.stack_bytes() * args.batch;
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let frames: Vec<u8> = (0..2 * stack).map(|_| rng.random()).collect();
    let device = sac.device().clone();
    // As the learner does per sampled batch: the blocks to tensors, frames to images.
    let batch = || {
        let b = Batch::from_slices(
            [&o, &a, &r, &d, &o2],
            args.batch,
            args.obs,
            args.act,
            &device,
        );
        if args.visual {
            b.with_frames(&frames[..stack], &frames[stack..], args.frames, frame)
        } else {
            b
        }
    };
    let warmup = if args.visual { 1 } else { 5 };
    for _ in 0..warmup {
        sac.update(&batch());
    }
    let task = if args.visual { "visual" } else { "state" };
    let gemm = armrl_policy::gemm::kernel();
    let rounds = if args.torch.is_some() {
        args.rounds.max(1)
    } else {
        1
    };
    let (ours, theirs, torch) = alternate(args, rounds, task, gemm, &mut sac, &batch)?;
    let ratios: Vec<f64> = theirs.iter().zip(&ours).map(|(t, o)| t / o).collect();
    let ms = median(&mut ours.clone());
    let flops = update_flops(args.batch, shape.features(), args.act, &hidden)
        + shape
            .encoder()
            .map_or(0.0, |e| encoder_flops(args.batch, &e, args.shared_encoder));
    let gflops = flops / (ms * 1e-3) / 1e9;
    let peak = peak::fp32_peak_gflops(args.threads);

    let torch_ms = (!theirs.is_empty()).then(|| median(&mut theirs.clone()));
    let speedup = (!ratios.is_empty()).then(|| median(&mut ratios.clone()));
    let figures = Figures {
        task,
        hidden,
        rounds,
        ours,
        theirs,
        ratios,
        torch,
        ms,
        flops,
        gflops,
        peak,
        torch_ms,
        speedup,
        kernel: kernel_text(gemm),
    };
    let report = figures.json(args);
    if args.json {
        println!("{report}");
        return Ok(());
    }
    figures.print(args);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flops_scale_with_batch_and_are_dominated_by_the_hidden_layer() {
        let f = update_flops(256, 21, 6, &[256, 256]);
        assert_eq!(update_flops(512, 21, 6, &[256, 256]), 2.0 * f);
        // 256×256 layers: 4 passes of the policy-sized and 12 of the critic-sized networks.
        let hidden_only = 2.0 * 256.0 * 256.0 * 256.0 * 16.0;
        assert!(f > hidden_only && f < 1.5 * hidden_only, "{f}");
    }

    #[test]
    fn encoder_flops_count_the_published_layers() {
        let shape = EncoderShape {
            in_channels: 3,
            height: 90,
            width: 160,
            channels: 32,
            kernel: 3,
            strides: vec![2, 2, 2, 1],
        };
        // 44×79, 21×39, 10×19, 8×17 outputs; 3 then 32 input channels; 9 taps.
        let layers = [
            2.0 * 3.0 * 32.0 * 9.0 * (44.0 * 79.0),
            2.0 * 32.0 * 32.0 * 9.0 * (21.0 * 39.0),
            2.0 * 32.0 * 32.0 * 9.0 * (10.0 * 19.0),
            2.0 * 32.0 * 32.0 * 9.0 * (8.0 * 17.0),
        ];
        let fwd: f64 = layers.iter().sum();
        let bwd = 2.0 * fwd - layers[0];
        assert_eq!(encoder_flops(1, &shape, true), 3.0 * fwd + bwd);
        assert_eq!(
            encoder_flops(2, &shape, false),
            2.0 * (4.0 * fwd + 2.0 * bwd)
        );
    }
}
