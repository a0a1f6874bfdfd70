//! The small commands: `armrl check`, `armrl robot inspect` and the hidden `armrl
//! env-digest`.

use crate::config;
use clap::Subcommand;
use std::path::PathBuf;

/// `armrl check`.
#[derive(Debug, Clone, clap::Args)]
pub struct CheckArgs {
    /// Experiment file (YAML).
    pub experiment: PathBuf,
}

/// `armrl robot …`.
#[derive(Debug, Clone, Subcommand)]
pub enum RobotCmd {
    /// Print, as JSON, what a URDF means at joint positions Q: every link's pose as rapier
    /// places it, the end-effector pose from armrl's kinematics beside rapier's, the
    /// end-effector Jacobian, the gravity torques g(q) and the mass matrix M(q).
    Inspect(InspectArgs),
}

/// `armrl robot inspect`.
#[derive(Debug, Clone, clap::Args)]
pub struct InspectArgs {
    /// A URDF file, or a built-in robot: `panda` or `ur5_stick`.
    pub urdf: String,
    /// Joint positions, rad, comma-separated, base to tip, e.g. 0,-0.3,0,-2.2,0,2,0.8.
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        required = true
    )]
    pub q: Vec<f32>,
    /// End-effector link (default: `panda_tcp` / `stick` for the built-ins, else the
    /// URDF's only leaf link).
    #[arg(long)]
    pub ee: Option<String>,
    /// Gravity in the base frame, m/s², comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        default_value = "0,0,-9.81"
    )]
    pub gravity: Vec<f32>,
}

/// `armrl env-digest`.
#[derive(Debug, Clone, clap::Args)]
pub struct EnvDigestArgs {
    /// `pusher` or `reacher`.
    #[arg(long)]
    pub task: String,
    /// The task's section (as in the experiment file's env.<task>) as a JSON object.
    #[arg(long, default_value = "{}")]
    pub config: String,
    /// The episode's seed.
    #[arg(long)]
    pub seed: u64,
    /// At most this many steps.
    #[arg(long, default_value_t = 1000)]
    pub max_steps: u32,
}

/// `armrl check`: the experiment with every default filled in, or why it is not valid
/// (exit code 2).
pub fn check(args: &CheckArgs) -> anyhow::Result<i32> {
    let path = &args.experiment;
    match config::Experiment::load(path) {
        Ok(exp) => {
            if let Some(w) = exp.env.pusher.warning() {
                eprintln!("armrl: warning: {w}");
            }
            if let Err(e) = armrl_run::acting::env_spec(&exp.env) {
                eprintln!("armrl: {}: {e}", path.display());
                return Ok(2);
            }
            print!("{}", serde_saphyr::to_string(&exp)?);
            eprintln!("armrl: {} is valid", path.display());
            Ok(0)
        }
        Err(e) => {
            eprintln!("armrl: {e}");
            Ok(2)
        }
    }
}

/// `armrl robot …`.
pub fn robot(cmd: &RobotCmd) -> anyhow::Result<i32> {
    match cmd {
        RobotCmd::Inspect(args) => robot_inspect(args),
    }
}

/// `armrl robot inspect`.
fn robot_inspect(args: &InspectArgs) -> anyhow::Result<i32> {
    use armrl_actor::robot::{Builtin, RobotModel};
    let (urdf, q, ee, gravity) = (
        args.urdf.as_str(),
        &args.q[..],
        args.ee.as_deref(),
        &args.gravity,
    );
    let gravity: [f32; 3] = gravity[..]
        .try_into()
        .map_err(|_| anyhow::anyhow!("--gravity needs 3 numbers, got {}", gravity.len()))?;
    let model = match urdf {
        "panda" => RobotModel::load_or(None, Builtin::Panda, ee.unwrap_or("panda_tcp"))?,
        "ur5_stick" => RobotModel::load_or(None, Builtin::Ur5Stick, ee.unwrap_or("stick"))?,
        path => {
            let path = std::path::Path::new(path);
            let ee = match ee {
                Some(e) => e.to_owned(),
                None => armrl_actor::robot::only_leaf_link(path)?,
            };
            RobotModel::load(Some(path), &ee)?
        }
    };
    let report = armrl_actor::robot::inspect::inspect(&model, q, gravity)
        .map_err(|e| anyhow::anyhow!("{}: {e}", model.source_name))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(0)
}

/// `armrl env-digest`: one seeded episode's fingerprint (see
/// [`armrl_actor::env::rollout_digest`]).
pub fn env_digest(args: &EnvDigestArgs) -> anyhow::Result<()> {
    use armrl_actor::env::{pusher::Pusher, reacher::Reacher};
    let config = &args.config;
    let what = |e: serde_json::Error| anyhow::anyhow!("--config: {e}");
    let mut env: Box<dyn armrl_actor::env::Env> = match args.task.as_str() {
        "pusher" => Box::new(Pusher::new(&serde_json::from_str(config).map_err(what)?)?),
        "reacher" => Box::new(Reacher::new(&serde_json::from_str(config).map_err(what)?)?),
        other => anyhow::bail!("--task {other}: armrl has pusher and reacher"),
    };
    let (hash, steps) = armrl_actor::env::rollout_digest(env.as_mut(), args.seed, args.max_steps);
    println!(
        "{}",
        serde_json::json!({ "digest": hash.to_string(), "steps": steps })
    );
    Ok(())
}

/// `armrl certs …`.
#[derive(Debug, clap::Subcommand)]
pub enum CertsCmd {
    /// Make a run's certificates in DIR: its own authority (ca.pem, ca.key), the learner
    /// host's certificate for the names actor hosts reach it by (learner.pem, learner.key)
    /// and a joining certificate (join.pem, join.key); private keys 0600. The learner host
    /// keeps DIR (`armrl train … --listen quic/0.0.0.0:7447 --certs DIR`); each actor host
    /// gets ca.pem, join.pem and join.key (`armrl join quic/HOST:7447 --certs DIR2`), over a
    /// channel you trust (scp).
    New(CertsNewArgs),
}

/// Options of `armrl certs new`.
#[derive(Debug, clap::Args)]
pub struct CertsNewArgs {
    /// The directory to write (created if missing; refused if it holds an authority).
    pub dir: std::path::PathBuf,
    /// A DNS name or IP address actor hosts connect to the learner host by (repeat it for
    /// several): its certificate is valid for these only, and `armrl join quic/HOST:PORT`
    /// checks HOST against them.
    #[arg(long = "name", value_name = "HOST", required = true)]
    pub names: Vec<String>,
}

/// `armrl certs …`: the exit code.
pub fn certs(cmd: &CertsCmd) -> anyhow::Result<i32> {
    let CertsCmd::New(args) = cmd;
    if args.dir.join("ca.pem").exists() {
        anyhow::bail!(
            "{} holds a run authority already (ca.pem): a new one would shut out every host given the old certificates; choose another directory",
            args.dir.display()
        );
    }
    let label = args
        .dir
        .file_name()
        .map_or("run".into(), |n| n.to_string_lossy().into_owned());
    let (learner, join) = armrl_gateway::certs::make_run(&args.dir, &label, &args.names)?;
    println!(
        "armrl: certificates in {dir}:\n  learner host (keep all of {dir}; ca.key signs certificates, keep it there only):\n    armrl train EXPERIMENT --listen quic/0.0.0.0:7447 --certs {dir} --secret-file FILE\n  each actor host: copy {ca}, {cert} and {key} into a directory DIR2, then\n    armrl join quic/{host}:7447 --certs DIR2 --secret-file FILE",
        dir = args.dir.display(),
        ca = join.ca.display(),
        cert = join.identity.cert.display(),
        key = join.identity.key.display(),
        host = args.names[0],
    );
    let _ = learner;
    Ok(0)
}
