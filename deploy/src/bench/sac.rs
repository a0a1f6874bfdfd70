//! `armrl bench sac`: the learner's SAC update on a random batch already in memory (as
//! `../shared/bench/torch_sac_reference.py` measures PyTorch), with the update's arithmetic
//! counted from the network shapes and set against the FP32 peak measured in the same run.
//! Given `--torch PYTHON`, runs the PyTorch reference beside it and reports the ratio.

use super::{median, peak};
use anyhow::{Context, Result};
use armrl_learner::sac::{Batch, Sac, SacParams};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::Instant;

/// Options of `armrl bench sac`.
#[derive(Debug, Clone)]
pub struct SacBenchArgs {
    /// Transitions per update.
    pub batch: usize,
    /// Threads of the tensor library.
    pub threads: usize,
    /// Hidden width (two layers).
    pub hidden: usize,
    /// Observation length.
    pub obs: usize,
    /// Action length.
    pub act: usize,
    /// Updates per timed repetition.
    pub updates: usize,
    /// A Python with torch, to run the reference beside.
    pub torch: Option<PathBuf>,
    /// The reference script.
    pub torch_script: PathBuf,
    /// Print JSON only.
    pub json: bool,
}

/// FLOPs of one SAC update, counted as 2·B·in·out per linear layer forward and twice that
/// backward: target (policy + 2 target critics forward), critics (forward + backward), policy
/// (policy forward + backward, critics forward + input-gradient backward).
pub fn update_flops(b: usize, obs: usize, act: usize, hidden: &[usize]) -> f64 {
    let linear = |dims: &[usize]| -> f64 {
        dims.windows(2)
            .map(|w| 2.0 * b as f64 * w[0] as f64 * w[1] as f64)
            .sum()
    };
    let mut pi = vec![obs];
    pi.extend_from_slice(hidden);
    pi.push(2 * act);
    let mut q = vec![obs + act];
    q.extend_from_slice(hidden);
    q.push(1);
    let (f_pi, f_q) = (linear(&pi), linear(&q));
    let target = f_pi + 2.0 * f_q;
    let critics = 2.0 * 3.0 * f_q;
    let policy = 3.0 * f_pi + 2.0 * 2.0 * f_q;
    target + critics + policy
}

/// A random batch: obs, action, reward, discount (1), next obs.
fn random_batch(b: usize, obs: usize, act: usize) -> [Vec<f32>; 5] {
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    let mut v = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    [v(b * obs), v(b * act), v(b), vec![1.0; b], v(b * obs)]
}

/// Runs the benchmark and prints its figures.
pub fn run(args: &SacBenchArgs) -> Result<()> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global()
        .context("cannot size the thread pool")?;
    let hidden = [args.hidden, args.hidden];
    let params = SacParams {
        gamma: 0.99,
        tau: 0.005,
        actor_lr: 3e-4,
        critic_lr: 3e-4,
        alpha_lr: 3e-4,
        init_alpha: 1.0,
        target_entropy: -(args.act as f32),
    };
    let mut sac = Sac::new(params, args.obs, args.act, &hidden, 0);
    let [o, a, r, d, o2] = random_batch(args.batch, args.obs, args.act);
    let device = sac.device().clone();
    let batch = Batch::from_slices(
        [&o, &a, &r, &d, &o2],
        args.batch,
        args.obs,
        args.act,
        &device,
    );
    for _ in 0..5 {
        sac.update(&batch);
    }
    let mut reps = Vec::new();
    for _ in 0..5 {
        let t0 = Instant::now();
        for _ in 0..args.updates {
            sac.update(&batch);
        }
        reps.push(t0.elapsed().as_secs_f64() * 1e3 / args.updates as f64);
    }
    let ms = median(&mut reps);
    let flops = update_flops(args.batch, args.obs, args.act, &hidden);
    let gflops = flops / (ms * 1e-3) / 1e9;
    let peak = peak::fp32_peak_gflops(args.threads);

    let torch = match &args.torch {
        Some(python) => {
            let out = std::process::Command::new(python)
                .arg(&args.torch_script)
                .args(["--task", "state", "--threads", &args.threads.to_string()])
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
                .output()
                .with_context(|| format!("cannot run {}", python.display()))?;
            if !out.status.success() {
                anyhow::bail!(
                    "the PyTorch reference failed:\n{}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            let line = String::from_utf8_lossy(&out.stdout);
            Some(
                serde_json::from_str::<serde_json::Value>(line.trim().lines().last().unwrap_or(""))
                    .context("the PyTorch reference printed no JSON")?,
            )
        }
        None => None,
    };
    let torch_ms = torch
        .as_ref()
        .and_then(|t| t["ms_per_update_median"].as_f64());
    let report = serde_json::json!({
        "task": "state",
        "batch": args.batch,
        "threads": args.threads,
        "hidden": hidden,
        "obs": args.obs,
        "act": args.act,
        "ms_per_update_median": ms,
        "updates_per_s": 1e3 / ms,
        "gflop_per_update": flops / 1e9,
        "achieved_gflops": gflops,
        "fp32_peak_gflops": peak,
        "fraction_of_peak": gflops / peak,
        "torch": torch,
        "speedup_vs_torch": torch_ms.map(|t| t / ms),
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    println!(
        "armrl SAC update (obs {}, action {}, MLP {}-{}, batch {}, {} thread(s)):",
        args.obs, args.act, args.hidden, args.hidden, args.batch, args.threads
    );
    println!(
        "  {ms:.3} ms per update (median of 5 × {}), {:.1} updates/s",
        args.updates,
        1e3 / ms
    );
    println!(
        "  {:.3} GFLOP per update, {gflops:.1} GFLOP/s = {:.1}% of the {peak:.1} GFLOP/s FP32 peak measured now",
        flops / 1e9,
        100.0 * gflops / peak
    );
    match torch_ms {
        Some(t) => println!(
            "  PyTorch reference: {t:.3} ms per update; armrl is {:.2}× its speed",
            t / ms
        ),
        None => println!(
            "  PyTorch beside it: armrl bench sac --torch .venv/bin/python  (or run: python3 {} --task state --threads {} --batch {})",
            args.torch_script.display(),
            args.threads,
            args.batch
        ),
    }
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
}
