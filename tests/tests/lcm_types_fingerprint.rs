//! Our fingerprints equal lcm-gen's, for every type of `lcmtypes/lcm` and `tests/fixtures/lcm*`:
//! read from the Python that Debian's lcm-gen 1.3.1 and PyPI's lcm-gen 1.5.3 emit (their
//! `_get_packed_fingerprint()`), and from the C that lcm-gen 1.3.1 emits, compiled and run.
//! Nothing is copied by hand: lcm-gen runs in the test.

#[path = "lcm_types_support/mod.rs"]
mod support;

use std::collections::BTreeMap;
use std::process::Command;

use support::*;

fn ours() -> BTreeMap<String, u64> {
    type_set(&all_dirs()).list().into_iter().collect()
}

fn python_fingerprints(lcm_gen_bin: &std::path::Path) -> BTreeMap<String, u64> {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().to_str().unwrap();
    lcm_gen(lcm_gen_bin, &["-p", "--ppath", p], &all_dirs());
    let out = crosscheck(&["fingerprints", p]);
    let v: BTreeMap<String, String> = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    v.into_iter()
        .map(|(k, h)| {
            (k, u64::from_str_radix(h.trim_start_matches("0x"), 16).unwrap_or_else(|e| panic!("{h}: {e}")))
        })
        .collect()
}

#[test]
fn fingerprints_equal_lcm_gen_python_1_3_1_and_1_5_3() {
    let ours = ours();
    assert!(ours.len() >= 20, "expected the whole catalog and the fixtures, found {}", ours.len());
    for (label, bin) in [("Debian lcm-gen 1.3.1", lcm_gen_debian()), ("PyPI lcm-gen 1.5.3", lcm_gen_pypi())] {
        let theirs = python_fingerprints(&bin);
        assert_eq!(
            theirs.keys().collect::<Vec<_>>(),
            ours.keys().collect::<Vec<_>>(),
            "{label} and lcmgen disagree on the set of types"
        );
        for (name, fp) in &ours {
            assert_eq!(
                theirs[name], *fp,
                "{label}: fingerprint of {name}: lcm-gen 0x{:016x}, lcmgen 0x{fp:016x}",
                theirs[name]
            );
        }
        // LCM's documented test vector, as lcm-gen itself computes it
        assert_eq!(theirs["exlcm.example_t"], 0x37553c5361f75516, "{label}");
    }
}

#[test]
fn fingerprints_equal_lcm_gen_c_compiled() {
    let ours = ours();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    lcm_gen(&lcm_gen_debian(), &["-c", "--c-cpath", d, "--c-hpath", d], &all_dirs());
    let mut c_names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| {
            e.unwrap().file_name().to_str().and_then(|n| n.strip_suffix(".c")).map(str::to_string)
        })
        .collect();
    c_names.sort();
    let by_c_name: BTreeMap<String, &String> = ours.keys().map(|n| (n.replace('.', "_"), n)).collect();
    assert_eq!(
        c_names,
        by_c_name.keys().cloned().collect::<Vec<_>>(),
        "lcm-gen -c emitted another set of types"
    );

    // base hashes as lcm-gen writes them into the C source
    for c in &c_names {
        let src = std::fs::read_to_string(dir.path().join(format!("{c}.c"))).unwrap();
        let at = src.find("uint64_t hash = (uint64_t)0x").unwrap_or_else(|| panic!("no base hash in {c}.c"));
        let hex: String = src[at + 28..].chars().take_while(char::is_ascii_hexdigit).collect();
        let base = u64::from_str_radix(&hex, 16).unwrap();
        let ours_base = type_set(&all_dirs()).base_hash(by_c_name[c]).unwrap();
        assert_eq!(base, ours_base, "base hash of {}", by_c_name[c]);
    }

    // full fingerprints from the compiled C code
    let mut main = String::from("#include <stdio.h>\n#include <stdint.h>\n");
    for c in &c_names {
        main.push_str(&format!("int64_t __{c}_get_hash(void);\n"));
    }
    main.push_str("int main(void) {\n");
    for c in &c_names {
        main.push_str(&format!("    printf(\"{c} %016llx\\n\", (unsigned long long)__{c}_get_hash());\n"));
    }
    main.push_str("    return 0;\n}\n");
    std::fs::write(dir.path().join("main_fingerprints.c"), main).unwrap();
    let exe = dir.path().join("fingerprints");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_string());
    let mut cmd = Command::new(cc);
    cmd.arg("-o").arg(&exe).arg("-I").arg(d);
    for c in &c_names {
        cmd.arg(dir.path().join(format!("{c}.c")));
    }
    cmd.arg(dir.path().join("main_fingerprints.c")).arg("-llcm");
    run(&mut cmd);
    let out = run(&mut Command::new(&exe));
    let mut n = 0;
    for line in out.lines() {
        let (c, hex) = line.split_once(' ').unwrap();
        let fp = u64::from_str_radix(hex, 16).unwrap();
        assert_eq!(fp, ours[by_c_name[c]], "C fingerprint of {}", by_c_name[c]);
        n += 1;
    }
    assert_eq!(n, c_names.len());
}

#[test]
fn compiled_constants_equal_the_generator_and_runtime_parse() {
    let ours = ours();
    let compiled = compiled_types();
    assert_eq!(compiled.len(), type_set(&compiled_dirs()).list().len());
    for (name, fp) in compiled {
        assert_eq!(ours[name], fp, "{name}: compiled FINGERPRINT differs from lcmgen's");
    }
    use lcmtypes::LcmMessage;
    assert_eq!(lcmtypes::fixtures::exlcm::Example::FINGERPRINT, 0x37553c5361f75516);
}
