//! One module per subcommand family. Each owns its clap types and a `run` function.

pub mod bench;
pub mod bench_ik;
pub mod bench_lasa;
pub mod bench_orientation;
pub mod doctor;
pub mod doctor_checks;
pub mod lab;
pub mod lab_hosts;
pub mod lab_plots;
pub mod lab_systemd;
pub mod lcm;
pub mod log;
pub mod log_diff;
pub mod log_export;
pub mod log_filter;
pub mod log_merge;
pub mod log_read;
pub mod log_slice;
pub mod logdiff;
pub mod netns;
pub mod netns_cmd;
pub mod node;
pub mod robot;
pub mod spy;
pub mod train;
pub mod udpm;
