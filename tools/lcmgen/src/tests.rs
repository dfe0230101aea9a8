//! Unit tests of the parser, the checks of a type set, the fingerprint and the Rust names.

use super::*;

const EXAMPLE: &str = "package exlcm;

struct example_t
{
    int64_t  timestamp;
    double   position[3];
    double   orientation[4];
    int32_t  num_ranges;
    int16_t  ranges[num_ranges];
    string   name;
    boolean  enabled;
}
";

fn err(src: &str) -> String {
    match TypeSet::from_sources(&[("t.lcm", src)]) {
        Ok(_) => panic!("expected an error for {src:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn tutorial_type_fingerprint_is_lcms_test_vector() {
    let set = TypeSet::from_sources(&[("example_t.lcm", EXAMPLE)]).unwrap();
    assert_eq!(set.fingerprint("exlcm.example_t"), Some(0x37553c5361f75516));
    // the base hash is the fingerprint rotated right by one bit (no nested types)
    assert_eq!(set.base_hash("exlcm.example_t"), Some(0x37553c5361f75516u64.rotate_right(1)));
}

#[test]
fn struct_and_package_names_are_not_hashed_but_member_names_are() {
    let a = TypeSet::from_sources(&[("a.lcm", "package a; struct x_t { int32_t n; double v[n]; }")]).unwrap();
    let b = TypeSet::from_sources(&[("b.lcm", "package b; struct y_t { int32_t n; double v[n]; }")]).unwrap();
    let c = TypeSet::from_sources(&[("c.lcm", "package a; struct x_t { int32_t m; double v[m]; }")]).unwrap();
    assert_eq!(a.fingerprint("a.x_t"), b.fingerprint("b.y_t"));
    assert_ne!(a.fingerprint("a.x_t"), c.fingerprint("a.x_t"));
}

#[test]
fn parses_every_construct_of_the_language() {
    let src = "
        // a file with everything
        package pkg.sub;
        /* the doc
         * of s_t */
        struct s_t {
            int8_t a; int16_t b; int32_t c; int64_t d; byte e; float f; double g; string h; boolean i;
            int32_t n, m;            // two at once
            double fixed[3][0x2];
            double mixed[n][3];
            string names[2][m];
            other.thing_t ext;       // another package
            local_t loc[n];          // this package
            const int32_t A = 1, B = -2, C = 0x10, D = 010;
            const int64_t BIG = -9223372036854775808;
            const double PI = 3.25, E = -1e-3, INF = inf;
            const float HALF = 0.5;
        }
        struct local_t { int32_t x; }
    ";
    let other = "package other; struct thing_t { int32_t y; }";
    let set = TypeSet::from_sources(&[("s.lcm", src), ("o.lcm", other)]).unwrap();
    let s = set.get("pkg.sub.s_t").unwrap();
    assert_eq!(s.comment.as_deref(), Some("the doc\nof s_t"));
    let names: Vec<&str> = s.members.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(
        names,
        ["a", "b", "c", "d", "e", "f", "g", "h", "i", "n", "m", "fixed", "mixed", "names", "ext", "loc"]
    );
    let prims: Vec<String> = s.members[..9].iter().map(|m| m.ty.lcm_name()).collect();
    assert_eq!(
        prims,
        ["int8_t", "int16_t", "int32_t", "int64_t", "byte", "float", "double", "string", "boolean"]
    );
    assert_eq!(s.member("m").unwrap().comment.as_deref(), Some("two at once"));
    assert_eq!(
        s.member("fixed").unwrap().dims,
        vec![Dim::Fixed { size: 3, text: "3".into() }, Dim::Fixed { size: 2, text: "0x2".into() }]
    );
    assert_eq!(
        s.member("mixed").unwrap().dims,
        vec![Dim::Variable { member: "n".into() }, Dim::Fixed { size: 3, text: "3".into() }]
    );
    assert_eq!(s.member("ext").unwrap().ty.lcm_name(), "other.thing_t");
    assert_eq!(s.member("loc").unwrap().ty.lcm_name(), "pkg.sub.local_t");
    let consts: Vec<(&str, ConstValue)> = s.constants.iter().map(|c| (c.name.as_str(), c.value)).collect();
    assert_eq!(
        consts[..4],
        [
            ("A", ConstValue::Int(1)),
            ("B", ConstValue::Int(-2)),
            ("C", ConstValue::Int(16)),
            ("D", ConstValue::Int(8))
        ]
    );
    assert_eq!(consts[4], ("BIG", ConstValue::Int(i64::MIN)));
    assert_eq!(consts[6], ("E", ConstValue::Float(-1e-3)));
    assert_eq!(consts[7], ("INF", ConstValue::Float(f64::INFINITY)));
    assert_eq!(s.constants[0].text, "1");
    assert_eq!(set.list().len(), 3);
    // nested types add to the fingerprint
    assert_ne!(set.fingerprint("pkg.sub.s_t"), set.base_hash("pkg.sub.s_t").map(|h| h.rotate_left(1)));
}

#[test]
fn struct_name_may_carry_its_package() {
    let set =
        TypeSet::from_sources(&[("t.lcm", "struct other.s { int32_t a; } struct plain_t { int32_t b; }")])
            .unwrap();
    let names: Vec<String> = set.list().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names, ["other.s", "plain_t"]);
}

#[test]
fn recursive_types_through_variable_arrays_have_finite_fingerprints() {
    let set = TypeSet::from_sources(&[(
        "t.lcm",
        "package p; struct node_t { int32_t n; node_t children[n]; p.node_t also[n]; }",
    )])
    .unwrap();
    // a type on the parent list contributes 0: fingerprint = rotl(base + 0 + 0)
    assert_eq!(set.fingerprint("p.node_t"), Some(set.base_hash("p.node_t").unwrap().rotate_left(1)));
}

#[test]
fn a_nested_type_used_twice_counts_twice() {
    let set = TypeSet::from_sources(&[(
        "t.lcm",
        "package p; struct inner_t { double x; } struct outer_t { inner_t a; inner_t b; }",
    )])
    .unwrap();
    let inner = set.fingerprint("p.inner_t").unwrap();
    let base = set.base_hash("p.outer_t").unwrap();
    assert_eq!(
        set.fingerprint("p.outer_t"),
        Some(base.wrapping_add(inner).wrapping_add(inner).rotate_left(1))
    );
}

#[test]
fn min_wire_size_counts_fixed_parts_only() {
    let set = TypeSet::from_sources(&[("t.lcm", EXAMPLE)]).unwrap();
    let t = TypeRef::User(QualifiedName { package: "exlcm".into(), name: "example_t".into() });
    // 8 + 24 + 32 + 4 + 0 + 5 + 1
    assert_eq!(set.min_wire_size(&t), 74);
}

#[test]
fn syntax_errors_say_where_and_what_was_expected() {
    assert_eq!(
        err("struct s_t { int32_t a }"),
        "t.lcm:1:24: expected `;` or `,` after member `a`, found `}`"
    );
    assert_eq!(
        err("struct s_t {\n  int32_t a;\n"),
        "t.lcm:3:1: expected `}` closing struct `s_t`, found end of file"
    );
    assert_eq!(
        err("struct s_t { int32_t 9a; }"),
        "t.lcm:1:22: expected a member name after type `int32_t`, found `9a`"
    );
    assert_eq!(err("strukt s_t { }"), "t.lcm:1:1: expected `struct` or `package`, found `strukt`");
    assert_eq!(
        err("struct s_t { double x[3; }"),
        "t.lcm:1:24: expected `]` after the array size of `x`, found `;`"
    );
    assert_eq!(
        err("package p\nstruct s_t { }"),
        "t.lcm:2:1: expected `;` after the package name, found `struct`"
    );
    assert_eq!(err("struct s_t { /* never closed "), "t.lcm:1:14: unterminated `/*` comment");
    assert_eq!(
        err("enum e { A }"),
        "t.lcm:1:1: `enum` is not supported (deprecated in LCM): use an integer member and `const` values"
    );
    assert_eq!(err("struct s_t { int32_t a; } ;"), "t.lcm:1:27: expected `struct` or `package`, found `;`");
    assert!(err("struct s_t { double @x; }")
        .contains("t.lcm:1:21: expected a member name after type `double`, found `@`"));
}

#[test]
fn semantic_errors_name_the_problem() {
    assert!(err("struct s_t { double x[m]; int32_t m; }").starts_with("t.lcm:1:23: unknown array length `m`: a variable dimension must name an integer member declared earlier"));
    assert!(err("struct s_t { byte n; double x[n]; }").contains("array length `n` must be an integer member"));
    assert!(
        err("struct s_t { double n; double x[n]; }").contains("array length `n` must be an integer member")
    );
    assert!(err("struct s_t { int32_t n[2]; double x[n]; }").contains("must not itself be an array"));
    assert!(err("struct s_t { int32_t a[0]; }").contains("t.lcm:1:24: array size `0` must be > 0"));
    assert!(err("struct s_t { int32_t a[-1]; }").contains("array size `-1` must be > 0"));
    assert!(err("struct s_t { int32_t a; string a; }")
        .contains("duplicate name `a` in struct `s_t` (first declared at t.lcm:1:22)"));
    assert!(err("struct s_t { int32_t a; const int32_t a = 1; }").contains("duplicate name `a`"));
    assert!(err("struct s_t { const int8_t A = 0xff; }")
        .contains("t.lcm:1:31: integer value `0xff` out of bounds for int8_t (-128..=127)"));
    assert!(err("struct s_t { const int64_t A = 0xffffffffffffffff; }").contains("out of bounds for int64_t"));
    assert!(err("struct s_t { const float A = 1e40; }").contains("value `1e40` out of range for float"));
    assert!(err("struct s_t { const string A = \"x\"; }")
        .contains("t.lcm:1:20: invalid type `string` for a const"));
    assert!(err("struct s_t { const int32_t A = 1.5; }").contains("expected an integer value, found `1.5`"));
    assert!(
        err("struct s_t { const double A = x1; }").contains("expected a floating-point value, found `x1`")
    );
    assert!(err("package p; struct s_t { q.missing_t m; }")
        .contains("member `m` of `p.s_t` has type `q.missing_t`, which no .lcm file of the set defines"));
    assert!(err("package p; struct s_t { int32_t a; } struct s_t { int32_t b; }")
        .contains("type `p.s_t` is defined twice (first at t.lcm:1:12)"));
    assert!(err("package p; struct a_t { b_t b; } struct b_t { a_t a[2]; }")
        .contains("contains itself through members of fixed size (p.a_t -> p.b_t -> p.a_t)"));
    assert!(err("package p; package q; struct s_t { int32_t a; }").contains("a second `package` statement"));
}

#[test]
fn fingerprint_clashes_are_refused_for_a_registry() {
    let set =
        TypeSet::from_sources(&[("t.lcm", "package p; struct a_t { int32_t x; } struct b_t { int32_t x; }")])
            .unwrap();
    let e = rust::emit(&set, &rust::Options::default()).unwrap_err().to_string();
    assert!(e.contains("`p.a_t` and `p.b_t` have the same fingerprint"), "{e}");
    assert!(rust::emit(&set, &rust::Options { registry: false, ..rust::Options::default() }).is_ok());
}

#[test]
fn rust_names() {
    assert_eq!(rust::rust_type_name("joint_state_t"), "JointState");
    assert_eq!(rust::rust_type_name("example_t"), "Example");
    assert_eq!(rust::rust_type_name("gmm_t"), "Gmm");
    assert_eq!(rust::rust_type_name("MyType"), "MyType");
    assert_eq!(rust::rust_type_name("_t"), "T");
    assert_eq!(rust::rust_type_name("pose2d_t"), "Pose2d");
    assert_eq!(rust::rust_ident("type"), "r#type");
    assert_eq!(rust::rust_ident("self"), "self_");
    assert_eq!(rust::rust_ident("utime"), "utime");
    let set = TypeSet::from_sources(&[(
        "t.lcm",
        "package p; struct foo_t { int32_t a; } struct foo { int32_t b; }",
    )])
    .unwrap();
    let e = rust::emit(&set, &rust::Options::default()).unwrap_err().to_string();
    assert!(e.contains("both map to the Rust name `p::Foo`"), "{e}");
}

#[test]
fn c_integers_follow_strtoll_base_0() {
    assert_eq!(parser_int("42"), Some(42));
    assert_eq!(parser_int("-0x1F"), Some(-31));
    assert_eq!(parser_int("017"), Some(15));
    assert_eq!(parser_int("0"), Some(0));
    assert_eq!(parser_int("08"), None);
    assert_eq!(parser_int("0x"), None);
}

fn parser_int(s: &str) -> Option<i128> {
    parser::parse_c_integer(s)
}

#[test]
fn files_in_a_directory_are_found_recursively_and_sorted() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    std::fs::write(dir.path().join("sub/b.lcm"), "package q; struct b_t { p.a_t a; }").unwrap();
    std::fs::write(dir.path().join("a.lcm"), "package p; struct a_t { int8_t x; }").unwrap();
    std::fs::write(dir.path().join("notes.txt"), "not lcm").unwrap();
    let set = TypeSet::load_dirs(&[dir.path()]).unwrap();
    assert_eq!(set.list().iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), ["p.a_t", "q.b_t"]);
    let empty = tempfile::tempdir().unwrap();
    assert!(TypeSet::load_dirs(&[empty.path()])
        .unwrap_err()
        .to_string()
        .starts_with("no .lcm files found under"));
    let e = TypeSet::load_dirs(&[&dir.path().join("missing")]).unwrap_err().to_string();
    assert!(e.starts_with("cannot read "), "{e}");
}
