//! `cdsp`: the command line of the CDSP robot stack.
//!
//! Every subcommand lives in its own module under `cmd/`; this file only wires clap to them.

mod cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "cdsp", version, about = "CDSP robot stack: learn, check and replay pose dynamics over LCM")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// LCM message types: list them with their fingerprints.
    #[command(subcommand)]
    Lcm(cmd::lcm::LcmCommand),
    /// LCM log files: print, inspect, compare, cut.
    #[command(subcommand)]
    Log(cmd::log::LogCommand),
    /// Benchmarks (LASA, orientation, IK); each writes JSON + Markdown into --out.
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
    /// Train a CDSP model from CSV demonstrations.
    Train(cmd::train::TrainArgs),
    /// Roll out a trained model from a start point.
    Rollout(cmd::train::RolloutArgs),
    /// Baxter model: forward and inverse kinematics.
    #[command(subcommand)]
    Robot(cmd::robot::RobotCommand),
    /// The main job: the paper's Baxter tasks end to end on the emulated arm.
    Lab(cmd::lab::LabArgs),
    /// Re-run one node on what it received in a session log and compare its outputs with the
    /// recorded ones (exit 0 identical, 1 diverged, 2 error).
    Replay(cmd::replay::ReplayArgs),
    /// Run one node of a session spec on this machine (a multi-host lab's per-host command).
    Node(cmd::node::NodeArgs),
    /// Watch an LCM udpm session live: channels, rates, lost messages, node health.
    Spy(cmd::spy::SpyArgs),
    /// LCM preflight: multicast route, TTL, receive buffers, self-test, other traffic, clocks.
    Doctor(cmd::doctor::DoctorArgs),
    /// Emulated lab hosts: network namespaces on one bridge, optionally lossy.
    #[command(subcommand)]
    Netns(cmd::netns_cmd::NetnsCommand),
}

fn main() -> anyhow::Result<()> {
    // Die quietly on a closed pipe (`cdsp log cat … | head`), as Unix tools do, instead of
    // panicking in println!.
    // SAFETY: called before any thread starts; SIG_DFL is always a valid disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    match cli.command {
        Command::Lcm(c) => cmd::lcm::run(c),
        // `cdsp log` exits 2 on an error, as `cdsp log diff` must (1 there means "different").
        Command::Log(c) => cmd::log::run(c).or_else(|e| {
            eprintln!("Error: {e:#}");
            std::process::exit(2)
        }),
        Command::Bench(c) => cmd::bench::run(c),
        Command::Train(a) => cmd::train::run_train(a),
        Command::Rollout(a) => cmd::train::run_rollout(a),
        Command::Robot(c) => cmd::robot::run(c),
        Command::Lab(a) => cmd::lab::run(a),
        Command::Node(a) => cmd::node::run(a),
        Command::Spy(a) => cmd::spy::run(a),
        Command::Replay(a) => match cmd::replay::run(a) {
            Ok(true) => Ok(()),
            Ok(false) => std::process::exit(1),
            Err(e) => {
                eprintln!("Error: {e:#}");
                std::process::exit(2)
            }
        },
        Command::Netns(c) => cmd::netns_cmd::run(c).or_else(|e| {
            eprintln!("Error: {e:#}");
            std::process::exit(1)
        }),
        // 0: every check passes, 1: one fails, 2: the command itself failed (a bad URL).
        Command::Doctor(a) => match cmd::doctor::run(a) {
            Ok(true) => Ok(()),
            Ok(false) => std::process::exit(1),
            Err(e) => {
                eprintln!("Error: {e:#}");
                std::process::exit(2)
            }
        },
    }
}
