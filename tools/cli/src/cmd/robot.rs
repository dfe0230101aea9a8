//! `cdsp robot fk|ik`: the Baxter model's forward and inverse kinematics from the command line.
//!
//! ```text
//! cdsp robot fk --arm left --q 0,0,0,0,0,0,0
//! {"position":[0.8151…,1.0101…,0.3210…],"orientation":[w,x,y,z]}
//! cdsp robot ik --arm left --pose 0.7,0.3,0.2,0,0,1,0 [--seed q1,…,q7] [--position-only]
//! {"joints":[…]}            (or a non-zero exit with the best residual in mm / deg)
//! ```
//! Poses are in the `base` frame, metres, quaternions scalar first; angles in radians.

use std::io::Write as _;

use anyhow::{bail, Context};
use robot::{Arm, AttemptBudget, Baxter, IkOptions, IkRequest, IkTarget, Pose, SeedMode};

#[derive(clap::Subcommand)]
pub enum RobotCommand {
    /// Forward kinematics: joint angles (s0,s1,e0,e1,w0,w1,w2) → gripper pose in `base`.
    Fk(FkArgs),
    /// Inverse kinematics: gripper pose in `base` → joint angles within the limits.
    Ik(IkArgs),
}

#[derive(clap::Args)]
pub struct FkArgs {
    /// Which arm: left or right.
    #[arg(long)]
    arm: String,
    /// Seven joint angles in radians, comma separated: s0,s1,e0,e1,w0,w1,w2.
    #[arg(long, allow_hyphen_values = true)]
    q: String,
}

#[derive(clap::Args)]
pub struct IkArgs {
    /// Which arm: left or right.
    #[arg(long)]
    arm: String,
    /// Target x,y,z (m) and quaternion qw,qx,qy,qz; with --position-only just x,y,z.
    #[arg(long, allow_hyphen_values = true)]
    pose: String,
    /// Seed joint angles (tried first; the answer prefers solutions near it).
    #[arg(long, allow_hyphen_values = true)]
    seed: Option<String>,
    /// Solve for the position only, orientation free.
    #[arg(long)]
    position_only: bool,
    /// Attempts (seed, mid-range, then random restarts) before giving up. Deterministic.
    #[arg(long, default_value_t = 2000)]
    attempts: usize,
}

fn numbers(what: &str, text: &str) -> anyhow::Result<Vec<f64>> {
    text.split(',')
        .map(|s| {
            let s = s.trim();
            s.parse::<f64>().with_context(|| format!("{what}: {s:?} is not a number"))
        })
        .collect()
}

fn json_array(v: &[f64]) -> String {
    let items: Vec<String> =
        v.iter().map(|x| serde_json::to_string(x).unwrap_or_else(|_| "null".into())).collect();
    format!("[{}]", items.join(","))
}

pub fn run(c: RobotCommand) -> anyhow::Result<()> {
    let baxter = Baxter::new().context("loading the shipped Baxter URDF")?;
    match c {
        RobotCommand::Fk(a) => {
            let arm: Arm = a.arm.parse()?;
            let q = numbers("--q", &a.q)?;
            let pose = baxter.arm(arm).fk(&q)?;
            writeln!(
                std::io::stdout(),
                "{{\"position\":{},\"orientation\":{}}}",
                json_array(&pose.xyz()),
                json_array(&pose.wxyz())
            )?;
        }
        RobotCommand::Ik(a) => {
            let arm: Arm = a.arm.parse()?;
            let v = numbers("--pose", &a.pose)?;
            let target = if a.position_only {
                if v.len() != 3 {
                    bail!("--pose with --position-only needs 3 numbers x,y,z, got {}", v.len());
                }
                let p = Pose::from_slices(&v, &[1.0, 0.0, 0.0, 0.0])?;
                IkTarget::Position(p.position)
            } else {
                IkTarget::Pose(Pose::from_xyz_wxyz(&v)?)
            };
            let seed = a.seed.as_deref().map(|s| numbers("--seed", s)).transpose()?;
            let req = IkRequest { target, seed_mode: SeedMode::Auto, user_seed: seed, current: None };
            let model = baxter.arm(arm);
            let resp = model
                .ik_request(&req, &mut AttemptBudget::new(a.attempts.max(1)), &IkOptions::default())
                .context("inverse kinematics")?;
            writeln!(std::io::stdout(), "{{\"joints\":{}}}", json_array(&resp.solution.q))?;
        }
    }
    Ok(())
}
