//! `armrl bench conv`: the visual encoder's convolutions one layer and one product at a time
//! — the forward pass, the weights' gradient and the input's — on the implicit GEMM the
//! learner and the actors run (`armrl_policy::implicit`) and on the im2col + GEMM path it
//! replaced (`armrl_policy::conv::im2col_*`, still the portable one), alternately in one
//! run, each set against the FP32 peak measured in the same run.

use super::{median, peak};
use anyhow::{Result, bail};
use armrl_policy::conv::{self, Layer};
use armrl_policy::gemm::Kernel;
use armrl_policy::implicit;
use std::time::Instant;

/// Options of `armrl bench conv`.
#[derive(Debug, Clone, clap::Args)]
pub struct ConvBenchArgs {
    /// Images per product (the SAC update's batch).
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Image width.
    #[arg(long, default_value_t = 160)]
    pub width: usize,
    /// Image height.
    #[arg(long, default_value_t = 90)]
    pub height: usize,
    /// Frames stacked per image (3 channels each).
    #[arg(long, default_value_t = 1)]
    pub frames: usize,
    /// Filters per convolution.
    #[arg(long, default_value_t = 32)]
    pub channels: usize,
    /// Strides of the 3 × 3 convolutions, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "2,2,2,1")]
    pub strides: Vec<usize>,
    /// Threads of each product.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Alternating measurements of the two paths; the speed-up is the median of the
    /// rounds' ratios.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Print one JSON object only.
    #[arg(long)]
    pub json: bool,
}

/// One of a layer's three products.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Product {
    Forward,
    WeightGrad,
    InputGrad,
}

impl Product {
    fn name(self) -> &'static str {
        match self {
            Product::Forward => "forward",
            Product::WeightGrad => "weights' gradient",
            Product::InputGrad => "input's gradient",
        }
    }
}

/// A layer's operands, random.
struct Operands {
    x: Vec<f32>,
    wm: Vec<f32>,
    bias: Vec<f32>,
    dy: Vec<f32>,
    out: Vec<f32>,
    dwm: Vec<f32>,
    db: Vec<f32>,
    dx: Vec<f32>,
}

fn operands(l: &Layer, batch: usize) -> Operands {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut values = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            })
            .collect()
    };
    let (ho, wo) = l.out();
    let rows = batch * ho * wo;
    let x = values(batch * l.h * l.w * l.c_in);
    Operands {
        wm: values(l.taps() * l.c_out),
        bias: values(l.c_out),
        dy: values(rows * l.c_out),
        out: vec![0.0; rows * l.c_out],
        dwm: vec![0.0; l.taps() * l.c_out],
        db: vec![0.0; l.c_out],
        dx: vec![0.0; x.len()],
        x,
    }
}

/// Milliseconds of one `product` of `l` on the implicit path (`implicit`) or im2col's: the
/// median of 3 repetitions after one untimed.
fn time(
    kernel: Kernel,
    implicit_path: bool,
    product: Product,
    l: &Layer,
    batch: usize,
    threads: usize,
    ops: &mut Operands,
) -> f64 {
    let once = |ops: &mut Operands| match (implicit_path, product) {
        (true, Product::Forward) => implicit::forward(
            kernel,
            l,
            &ops.x,
            batch,
            &ops.wm,
            &ops.bias,
            true,
            &mut ops.out,
            threads,
        ),
        (false, Product::Forward) => conv::im2col_forward(
            l,
            &ops.x,
            batch,
            &ops.wm,
            &ops.bias,
            true,
            &mut ops.out,
            threads,
        ),
        // Each with what the learner does beside it: the bias's gradient (fused on the
        // implicit path), the ReLU of the input's (fused likewise).
        (true, Product::WeightGrad) => implicit::weight_grad(
            kernel,
            l,
            &ops.x,
            batch,
            &ops.dy,
            &mut ops.dwm,
            &mut ops.db,
            threads,
        ),
        (false, Product::WeightGrad) => {
            conv::im2col_weight_grad(l, &ops.x, batch, &ops.dy, &mut ops.dwm, threads);
            ops.db.fill(0.0);
            for r in ops.dy.chunks_exact(l.c_out) {
                for (d, v) in ops.db.iter_mut().zip(r) {
                    *d += v;
                }
            }
        }
        (true, Product::InputGrad) => implicit::input_grad(
            kernel,
            l,
            &ops.dy,
            batch,
            &ops.wm,
            Some(&ops.x),
            &mut ops.dx,
            threads,
        ),
        (false, Product::InputGrad) => {
            conv::im2col_input_grad(l, &ops.dy, batch, &ops.wm, &mut ops.dx, threads);
            for (d, &x) in ops.dx.iter_mut().zip(&ops.x) {
                *d = if x > 0.0 { *d } else { 0.0 };
            }
        }
    };
    once(ops);
    let mut reps: Vec<f64> = (0..3)
        .map(|_| {
            let t0 = Instant::now();
            once(ops);
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    std::hint::black_box((&ops.out, &ops.dwm, &ops.dx));
    median(&mut reps)
}

/// One product's figures.
struct Row {
    layer: usize,
    l: Layer,
    product: Product,
    flops: f64,
    implicit_ms: Vec<f64>,
    im2col_ms: Vec<f64>,
}

/// Runs the benchmark.
pub fn run(args: &ConvBenchArgs) -> Result<()> {
    let kernel = armrl_policy::gemm::kernel();
    if !implicit::supported(kernel) {
        bail!(
            "the implicit convolutions run on AVX2 or AVX-512; this process's GEMM path is {} \
             ({}={})",
            kernel.describe(),
            armrl_policy::gemm::KERNEL_ENV,
            kernel.name()
        );
    }
    if args.batch == 0 || args.rounds == 0 || args.threads == 0 {
        bail!("--batch, --rounds and --threads must be at least 1");
    }
    if args.strides.is_empty() || args.strides.contains(&0) {
        bail!("--strides: give one stride of at least 1 per convolution");
    }
    let layers = {
        let (mut h, mut w) = (args.height, args.width);
        for (i, &s) in args.strides.iter().enumerate() {
            if h < 3 || w < 3 {
                bail!(
                    "--strides: convolution {} gets a {w} × {h} map, smaller than its 3 × 3 \
                     kernel",
                    i + 1
                );
            }
            (h, w) = ((h - 3) / s + 1, (w - 3) / s + 1);
        }
        conv::layers(
            args.height,
            args.width,
            3 * args.frames,
            args.channels,
            3,
            &args.strides,
        )
    };
    let mut rows = Vec::new();
    let mut all_ops: Vec<Operands> = layers.iter().map(|l| operands(l, args.batch)).collect();
    for (n, l) in layers.iter().enumerate() {
        let (ho, wo) = l.out();
        let flops = 2.0 * (args.batch * ho * wo * l.taps() * l.c_out) as f64;
        // The learner needs no gradient of the images.
        let products: &[Product] = if n == 0 {
            &[Product::Forward, Product::WeightGrad]
        } else {
            &[Product::Forward, Product::WeightGrad, Product::InputGrad]
        };
        for &product in products {
            rows.push(Row {
                layer: n,
                l: *l,
                product,
                flops,
                implicit_ms: Vec::new(),
                im2col_ms: Vec::new(),
            });
        }
    }
    for round in 0..args.rounds {
        if !args.json && args.rounds > 1 {
            eprintln!("round {} of {}", round + 1, args.rounds);
        }
        for row in rows.iter_mut() {
            let ops = &mut all_ops[row.layer];
            let a = time(
                kernel,
                true,
                row.product,
                &row.l,
                args.batch,
                args.threads,
                ops,
            );
            let b = time(
                kernel,
                false,
                row.product,
                &row.l,
                args.batch,
                args.threads,
                ops,
            );
            row.implicit_ms.push(a);
            row.im2col_ms.push(b);
        }
    }
    let peak = peak::fp32_peak_gflops(args.threads);
    let cpu = super::cpu_name();
    let summary = |r: &Row| {
        let implicit_ms = median(&mut r.implicit_ms.clone());
        let im2col_ms = median(&mut r.im2col_ms.clone());
        let mut ratios: Vec<f64> = r
            .im2col_ms
            .iter()
            .zip(&r.implicit_ms)
            .map(|(b, a)| b / a)
            .collect();
        (implicit_ms, im2col_ms, median(&mut ratios))
    };
    let (mut total_implicit, mut total_im2col, mut total_flops) = (0.0, 0.0, 0.0);
    let mut json_rows = Vec::new();
    for r in &rows {
        let (a, b, ratio) = summary(r);
        total_implicit += a;
        total_im2col += b;
        total_flops += r.flops;
        json_rows.push(serde_json::json!({
            "layer": r.layer + 1,
            "input": [r.l.h, r.l.w, r.l.c_in],
            "filters": r.l.c_out,
            "stride": r.l.stride,
            "product": r.product.name(),
            "gflop": r.flops / 1e9,
            "implicit_ms": a,
            "implicit_fraction_of_peak": r.flops / (a * 1e-3) / 1e9 / peak,
            "im2col_ms": b,
            "im2col_fraction_of_peak": r.flops / (b * 1e-3) / 1e9 / peak,
            "speedup_median": ratio,
            "implicit_ms_rounds": r.implicit_ms,
            "im2col_ms_rounds": r.im2col_ms,
        }));
    }
    let report = serde_json::json!({
        "cpu": cpu,
        "kernel": kernel.name(),
        "threads": args.threads,
        "batch": args.batch,
        "rounds": args.rounds,
        "fp32_peak_gflops": peak,
        "products": json_rows,
        "total": {
            "gflop": total_flops / 1e9,
            "implicit_ms": total_implicit,
            "implicit_fraction_of_peak": total_flops / (total_implicit * 1e-3) / 1e9 / peak,
            "im2col_ms": total_im2col,
            "im2col_fraction_of_peak": total_flops / (total_im2col * 1e-3) / 1e9 / peak,
            "speedup": total_im2col / total_implicit,
        },
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    println!(
        "armrl bench conv: {} × {} × {} images, batch {}, {} filters 3 × 3, strides {:?}, {} \
         thread(s), {}; {cpu}",
        args.width,
        args.height,
        3 * args.frames,
        args.batch,
        args.channels,
        args.strides,
        args.threads,
        kernel.describe()
    );
    println!(
        "FP32 peak measured now: {peak:.1} GFLOP/s; medians of {} alternating rounds",
        args.rounds
    );
    println!(
        "{:<28} {:<18} {:>7} {:>20} {:>20} {:>8}",
        "layer (input → filters, s)",
        "product",
        "GFLOP",
        "implicit ms (peak)",
        "im2col ms (peak)",
        "speed-up"
    );
    for r in &rows {
        let (a, b, ratio) = summary(r);
        let shape = format!(
            "{}: {}×{}×{} → {}, s{}",
            r.layer + 1,
            r.l.w,
            r.l.h,
            r.l.c_in,
            r.l.c_out,
            r.l.stride
        );
        let pct = |ms: f64| 100.0 * r.flops / (ms * 1e-3) / 1e9 / peak;
        println!(
            "{shape:<28} {:<18} {:>7.3} {:>12.1} ({:>4.1}%) {:>12.1} ({:>4.1}%) {:>7.2}×",
            r.product.name(),
            r.flops / 1e9,
            a,
            pct(a),
            b,
            pct(b),
            ratio
        );
    }
    let pct = |ms: f64| 100.0 * total_flops / (ms * 1e-3) / 1e9 / peak;
    println!(
        "{:<28} {:<18} {:>7.3} {:>12.1} ({:>4.1}%) {:>12.1} ({:>4.1}%) {:>7.2}×",
        "all",
        "",
        total_flops / 1e9,
        total_implicit,
        pct(total_implicit),
        total_im2col,
        pct(total_im2col),
        total_im2col / total_implicit
    );
    Ok(())
}
