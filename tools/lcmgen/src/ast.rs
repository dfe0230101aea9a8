//! The syntax tree of the LCM type language, as produced by [`crate::parse_str`].
//!
//! ```
//! let file = lcmgen::parse_str("package p; struct s_t { int32_t n; double x[n][3]; }", "s.lcm").unwrap();
//! let s = &file.structs[0];
//! assert_eq!(s.name.full(), "p.s_t");
//! assert_eq!(s.members[1].dims.len(), 2);
//! ```

use std::fmt;

/// A position in a source file (1-based line and column, column counted in characters).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pos {
    pub file: String,
    pub line: usize,
    pub col: usize,
}

impl fmt::Display for Pos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}", self.file, self.line, self.col)
    }
}

/// The primitive types of LCM.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Primitive {
    Int8,
    Int16,
    Int32,
    Int64,
    Byte,
    Float,
    Double,
    String,
    Boolean,
}

impl Primitive {
    /// Every primitive, in the order of the LCM documentation.
    pub const ALL: [Primitive; 9] = [
        Primitive::Int8,
        Primitive::Int16,
        Primitive::Int32,
        Primitive::Int64,
        Primitive::Byte,
        Primitive::Float,
        Primitive::Double,
        Primitive::String,
        Primitive::Boolean,
    ];

    /// The LCM spelling, which is also what the fingerprint hashes.
    pub fn lcm_name(self) -> &'static str {
        match self {
            Primitive::Int8 => "int8_t",
            Primitive::Int16 => "int16_t",
            Primitive::Int32 => "int32_t",
            Primitive::Int64 => "int64_t",
            Primitive::Byte => "byte",
            Primitive::Float => "float",
            Primitive::Double => "double",
            Primitive::String => "string",
            Primitive::Boolean => "boolean",
        }
    }

    pub fn from_lcm_name(s: &str) -> Option<Primitive> {
        Primitive::ALL.into_iter().find(|p| p.lcm_name() == s)
    }

    /// Smallest number of bytes one value takes on the wire (a string: length + NUL).
    pub fn min_wire_size(self) -> usize {
        match self {
            Primitive::Int8 | Primitive::Byte | Primitive::Boolean => 1,
            Primitive::Int16 => 2,
            Primitive::Int32 | Primitive::Float => 4,
            Primitive::Int64 | Primitive::Double => 8,
            Primitive::String => 5,
        }
    }

    /// Types that may be the length of a variable-size array (lcm-gen's rule).
    pub fn is_dimension_type(self) -> bool {
        matches!(self, Primitive::Int8 | Primitive::Int16 | Primitive::Int32 | Primitive::Int64)
    }

    /// Types that may carry a `const` (lcm-gen's rule: no byte, boolean or string).
    pub fn is_const_type(self) -> bool {
        matches!(
            self,
            Primitive::Int8
                | Primitive::Int16
                | Primitive::Int32
                | Primitive::Int64
                | Primitive::Float
                | Primitive::Double
        )
    }
}

/// A fully qualified type name: `package.name`, the package possibly empty or dotted (`a.b`).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct QualifiedName {
    pub package: String,
    pub name: String,
}

impl QualifiedName {
    /// `pkg.name`, or `name` for a type outside any package.
    pub fn full(&self) -> String {
        if self.package.is_empty() {
            self.name.clone()
        } else {
            format!("{}.{}", self.package, self.name)
        }
    }
}

impl fmt::Display for QualifiedName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.full())
    }
}

/// The type of a member: a primitive or a user struct.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TypeRef {
    Primitive(Primitive),
    User(QualifiedName),
}

impl TypeRef {
    /// The name as lcm-gen records it (`double`, `pkg.type_t`).
    pub fn lcm_name(&self) -> String {
        match self {
            TypeRef::Primitive(p) => p.lcm_name().to_string(),
            TypeRef::User(q) => q.full(),
        }
    }
}

/// One array dimension.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Dim {
    /// `[3]`: `text` is the size as written (`3`, `0x3`), which is what the fingerprint hashes.
    Fixed { size: usize, text: String },
    /// `[n]`: the length is the value of the earlier integer member `n`.
    Variable { member: String },
}

impl Dim {
    /// The size text the fingerprint hashes.
    pub fn text(&self) -> &str {
        match self {
            Dim::Fixed { text, .. } => text,
            Dim::Variable { member } => member,
        }
    }

    pub fn is_variable(&self) -> bool {
        matches!(self, Dim::Variable { .. })
    }
}

/// A data member of a struct.
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    pub name: String,
    pub ty: TypeRef,
    pub dims: Vec<Dim>,
    /// Comments written just before the member or after it on the same line.
    pub comment: Option<String>,
    pub pos: Pos,
}

/// The value of a constant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConstValue {
    Int(i64),
    Float(f64),
}

/// `const int32_t NAME = VALUE;`
#[derive(Debug, Clone, PartialEq)]
pub struct Const {
    pub name: String,
    pub ty: Primitive,
    pub value: ConstValue,
    /// The value as written in the file.
    pub text: String,
    pub comment: Option<String>,
    pub pos: Pos,
}

/// A struct definition.
#[derive(Debug, Clone, PartialEq)]
pub struct Struct {
    pub name: QualifiedName,
    pub members: Vec<Member>,
    pub constants: Vec<Const>,
    pub comment: Option<String>,
    pub pos: Pos,
}

impl Struct {
    pub fn member(&self, name: &str) -> Option<&Member> {
        self.members.iter().find(|m| m.name == name)
    }
}

/// One parsed `.lcm` file.
#[derive(Debug, Clone, PartialEq)]
pub struct LcmFile {
    pub path: String,
    /// The `package` statement's name, empty if there is none.
    pub package: String,
    pub structs: Vec<Struct>,
}
