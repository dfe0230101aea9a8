//! The same bits on any x86-64 machine (docs/replay.md): a trained model must not depend on which
//! CPU trains it. On one machine, the settings that make OpenBLAS and glibc pick the code another
//! CPU would get (`OPENBLAS_CORETYPE`, `GLIBC_TUNABLES` masking FMA/AVX2) must leave an
//! orientation model's reproductions and certificates and a 3-D position model file
//! byte-identical; no binary of the lab may import a transcendental function from glibc (they
//! come from tools/portable-math); and nalgebra's large products must be the plain loop, not a
//! CPU-chosen fused kernel.

use std::path::{Path, PathBuf};
use std::process::Command;

/// glibc 2.36's name for the mask (the older `AVX2_Usable` spelling is silently ignored).
const NO_FMA: &str = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F";

/// (label, environment) of each run; every run starts from an environment without either
/// variable, since some machines set `OPENBLAS_CORETYPE` for all processes.
const CONFIGS: &[(&str, &[(&str, &str)])] = &[
    ("default", &[]),
    ("OPENBLAS_CORETYPE=Sandybridge", &[("OPENBLAS_CORETYPE", "Sandybridge")]),
    ("OPENBLAS_CORETYPE=Prescott", &[("OPENBLAS_CORETYPE", "Prescott")]),
    ("GLIBC_TUNABLES without FMA/AVX2", &[("GLIBC_TUNABLES", NO_FMA)]),
];

fn cdsp(env: &[(&str, &str)], args: &[&str], out: &Path) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cdsp"));
    c.env_remove("OPENBLAS_CORETYPE").env_remove("GLIBC_TUNABLES").envs(env.iter().copied());
    let o = c.args(args).arg("--out").arg(out).output().unwrap();
    assert!(
        o.status.success(),
        "cdsp {args:?} under {env:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Three demonstrations of a 3-D reaching motion (metres, 2 s, 100 samples), with different
/// starts and bends, written with every digit (`{}` prints the shortest exact form).
fn write_demos(dir: &Path) -> Vec<PathBuf> {
    let goal = [0.70, -0.10, 0.20];
    let starts = [[0.55, 0.25, 0.05], [0.60, 0.30, 0.12], [0.50, 0.20, 0.10]];
    starts
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut csv = String::from("t,x,y,z\n");
            for n in 0..100 {
                let t = n as f64 * 0.02;
                let u = t / 1.98;
                let blend = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
                let bend = 0.04 * (1.0 + 0.3 * i as f64) * (std::f64::consts::PI * u).sin();
                let p: Vec<f64> = (0..3)
                    .map(|d| s[d] + (goal[d] - s[d]) * blend + if d == 2 { bend } else { 0.0 })
                    .collect();
                csv.push_str(&format!("{t},{},{},{}\n", p[0], p[1], p[2]));
            }
            let path = dir.join(format!("demo{i}.csv"));
            std::fs::write(&path, csv).unwrap();
            path
        })
        .collect()
}

/// Every file under `dir`, relative path → bytes, in a fixed order.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                v.push((p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    v.sort();
    v
}

/// The trained outputs of one configuration: the orientation model's reproductions and
/// certificates (`--out DIR/cdsp`: every number printed exactly) and the position model file.
fn train_all(root: &Path, env: &[(&str, &str)], demos: &[PathBuf]) -> Vec<(String, Vec<u8>)> {
    std::fs::create_dir_all(root).unwrap();
    let orient = root.join("orientation");
    cdsp(env, &["bench", "orientation", "--n", "1", "--refine", "1"], &orient);
    let pos = root.join("position.json");
    let mut args = vec!["train", "--k", "3", "--demos"];
    args.extend(demos.iter().map(|p| p.to_str().unwrap()));
    cdsp(env, &args, &pos);
    let mut out = files(&orient.join("cdsp"));
    assert!(out.iter().any(|(n, _)| n.ends_with(".csv")), "no reproductions in {}", orient.display());
    out.push(("position.json".into(), std::fs::read(&pos).unwrap()));
    out
}

#[test]
fn models_do_not_depend_on_the_cpu_dispatch_settings() {
    let tmp = tempfile::tempdir().unwrap();
    let demos = write_demos(tmp.path());
    let (base_label, base_env) = CONFIGS[0];
    let base = train_all(&tmp.path().join("0"), base_env, &demos);
    for (i, (label, env)) in CONFIGS.iter().enumerate().skip(1) {
        let got = train_all(&tmp.path().join(i.to_string()), env, &demos);
        assert_eq!(
            got.iter().map(|f| &f.0).collect::<Vec<_>>(),
            base.iter().map(|f| &f.0).collect::<Vec<_>>(),
            "{label}: other files than {base_label}"
        );
        for ((name, a), (_, b)) in base.iter().zip(&got) {
            assert!(a == b, "{name} differs between {base_label} and {label}");
        }
    }
}

fn cpu_has_fma() -> bool {
    std::fs::read_to_string("/proc/cpuinfo")
        .unwrap()
        .lines()
        .find(|l| l.starts_with("flags"))
        .is_some_and(|l| l.split_whitespace().any(|f| f == "fma"))
}

/// The control for the test above: on a CPU with FMA the mask does change glibc's own `exp`
/// and `sin` (python3's `math` calls them), so the identical models are not an accident of a
/// mask that does nothing.
#[test]
fn the_glibc_mask_changes_glibc_results_on_this_cpu() {
    let script = "import math, struct, hashlib\n\
                  h = hashlib.sha256()\n\
                  for i in range(200000):\n    \
                      x = (i - 100000) * 1.37e-4\n    \
                      h.update(struct.pack('<dd', math.exp(x), math.sin(x)))\n\
                  print(h.hexdigest())";
    let run = |env: &[(&str, &str)]| {
        let o = Command::new("python3")
            .env_remove("GLIBC_TUNABLES")
            .envs(env.iter().copied())
            .args(["-c", script])
            .output()
            .expect("python3 (tools/setup.sh installs it)");
        assert!(o.status.success(), "python3 failed: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let plain = run(&[]);
    let masked = run(&[("GLIBC_TUNABLES", NO_FMA)]);
    if cpu_has_fma() {
        assert_ne!(plain, masked, "GLIBC_TUNABLES={NO_FMA} changed nothing in glibc's exp/sin");
    } else {
        // Without FMA glibc already runs its SSE2 variants: the mask has nothing to remove.
        assert_eq!(plain, masked, "no FMA on this CPU, yet the mask changed glibc's exp/sin");
    }
}

/// The lab's binaries: `cdsp` and every node binary it starts (one per `nodes/src/bin/*.rs`).
fn lab_binaries() -> Vec<PathBuf> {
    let cdsp = PathBuf::from(env!("CARGO_BIN_EXE_cdsp"));
    let dir = cdsp.parent().unwrap().to_path_buf();
    let bins = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../nodes/src/bin");
    let mut v = vec![cdsp];
    for e in std::fs::read_dir(&bins).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "rs") {
            let exe = dir.join(p.file_stem().unwrap());
            assert!(
                exe.exists(),
                "{} is missing: `cargo build --release --workspace` builds it",
                exe.display()
            );
            v.push(exe);
        }
    }
    v.sort();
    v
}

#[test]
fn no_lab_binary_imports_a_transcendental_function_from_glibc() {
    for exe in lab_binaries() {
        let o =
            Command::new("nm").args(["-D", "--undefined-only"]).arg(&exe).output().expect("nm (binutils)");
        assert!(o.status.success(), "nm {}: {}", exe.display(), String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8(o.stdout).unwrap();
        let imported: Vec<&str> = text
            .lines()
            .filter_map(|l| l.split_whitespace().last())
            .map(|s| s.split('@').next().unwrap())
            .filter(|s| portable_math::ROUTED.contains(s))
            .collect();
        assert!(imported.is_empty(), "{} imports {imported:?} from glibc", exe.display());
        // The check sees imports at all: every binary takes malloc from glibc.
        assert!(text.lines().any(|l| l.contains("malloc")), "{}: no imports listed", exe.display());
    }
}

/// nalgebra multiplies dynamic matrices whose every dimension exceeds 5 with matrixmultiply, which
/// would pick an AVX-512, FMA or AVX kernel by the CPU at run time; `.cargo/config.toml` builds it
/// with its portable kernel only, whose sums are the plain k-ordered loop below (no fused
/// multiply-add), bit for bit on every CPU. On a CPU with FMA the fused kernels round
/// differently, so without that setting this fails here.
#[test]
fn large_nalgebra_products_are_the_plain_loop() {
    let (n, m, p) = (9, 13, 11);
    let entry = |i: usize, j: usize, s: f64| ((i * 31 + j * 17) as f64 * s).sin() * 1.0e3 + 0.1 * j as f64;
    let a = nalgebra::DMatrix::from_fn(n, m, |i, j| entry(i, j, 0.37));
    let b = nalgebra::DMatrix::from_fn(m, p, |i, j| entry(i, j, 0.53));
    let c = &a * &b;
    for i in 0..n {
        for j in 0..p {
            let mut s = 0.0;
            for k in 0..m {
                s += a[(i, k)] * b[(k, j)];
            }
            assert_eq!(c[(i, j)].to_bits(), s.to_bits(), "({i}, {j}): {} vs {s}", c[(i, j)]);
        }
    }
}
