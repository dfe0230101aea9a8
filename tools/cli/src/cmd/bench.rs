//! `cdsp bench …`: dispatch to the benchmark modules.

use clap::Subcommand;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// The LASA handwriting benchmark (position dynamics, 30 shapes).
    Lasa(super::bench_lasa::LasaArgs),
    /// The synthetic orientation benchmark of the paper's Sect. 5.2 (CDSP vs orientation DMP).
    Orientation(super::bench_orientation::OrientationArgs),
    /// The TRAC-IK protocol on both Baxter arms, plus a tracking run and a pose-stream run.
    Ik(super::bench_ik::IkArgs),
}

pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    match cmd {
        BenchCommand::Lasa(a) => super::bench_lasa::run(a),
        BenchCommand::Orientation(a) => super::bench_orientation::run(a),
        BenchCommand::Ik(a) => super::bench_ik::run(a),
    }
}
