//! Lexer and parser of the LCM type language (the grammar lcm-gen 1.3.1 accepts).
//!
//! Accepted: `package a.b;`, `struct name { ... }` (several per file), members with several names
//! per declaration (`int32_t a, b[3];`), fixed and variable dimensions in any mix, types of other
//! packages (`pkg.type_t`), `const` declarations of integer and floating types with several names
//! per line, decimal / hex / octal (C `strtoll` base 0) / negative values, and `//` and `/* */`
//! comments. Not accepted: the deprecated `enum`. Errors carry `file:line:col` and say what was
//! expected.
//!
//! ```
//! let err = lcmgen::parse_str("struct s_t { int32_t a }", "bad.lcm").unwrap_err();
//! assert_eq!(err.to_string(), "bad.lcm:1:24: expected `;` or `,` after member `a`, found `}`");
//! ```

use crate::ast::{Const, ConstValue, Dim, LcmFile, Member, Pos, Primitive, QualifiedName, Struct, TypeRef};
use crate::Error;

#[derive(Debug, Clone, PartialEq)]
enum Kind {
    /// identifier-like, dots allowed: `pkg.type_t`, `int32_t`, `inf`
    Word(String),
    /// starts like a number: `3`, `-2`, `0x10`, `1.5e-3`
    Number(String),
    Punct(char),
    /// a quoted string: never valid in LCM, lexed so the error can say so
    Quoted(String),
    Other(char),
    Eof,
}

impl Kind {
    fn describe(&self) -> String {
        match self {
            Kind::Word(w) => format!("`{w}`"),
            Kind::Number(n) => format!("`{n}`"),
            Kind::Punct(c) | Kind::Other(c) => format!("`{c}`"),
            Kind::Quoted(s) => format!("string literal \"{s}\""),
            Kind::Eof => "end of file".to_string(),
        }
    }
}

#[derive(Debug, Clone)]
struct Comment {
    text: String,
    line: usize,
}

#[derive(Debug, Clone)]
struct Token {
    kind: Kind,
    line: usize,
    col: usize,
    /// Comments between the previous token and this one.
    comments: Vec<Comment>,
}

fn lex(src: &str, file: &str) -> Result<Vec<Token>, Error> {
    let chars: Vec<char> = src.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line, mut col) = (0usize, 1usize, 1usize);
    let mut comments = Vec::new();
    let err = |line, col, message: String| Error::Syntax {
        pos: Pos { file: file.to_string(), line, col },
        message,
    };
    macro_rules! advance {
        () => {{
            if chars[i] == '\n' {
                line += 1;
                col = 1;
            } else {
                col += 1;
            }
            i += 1;
        }};
    }
    while i < chars.len() {
        let c = chars[i];
        if c.is_whitespace() {
            advance!();
            continue;
        }
        if c == '/' && chars.get(i + 1) == Some(&'/') {
            let start = line;
            let mut text = String::new();
            advance!();
            advance!();
            while i < chars.len() && chars[i] != '\n' {
                text.push(chars[i]);
                advance!();
            }
            comments
                .push(Comment { text: text.trim().trim_start_matches('/').trim().to_string(), line: start });
            continue;
        }
        if c == '/' && chars.get(i + 1) == Some(&'*') {
            let (start_line, start_col) = (line, col);
            let mut text = String::new();
            advance!();
            advance!();
            loop {
                if i >= chars.len() {
                    return Err(err(start_line, start_col, "unterminated `/*` comment".to_string()));
                }
                if chars[i] == '*' && chars.get(i + 1) == Some(&'/') {
                    advance!();
                    advance!();
                    break;
                }
                text.push(chars[i]);
                advance!();
            }
            let cleaned: Vec<&str> = text
                .lines()
                .map(|l| l.trim().trim_start_matches('*').trim())
                .filter(|l| !l.is_empty())
                .collect();
            comments.push(Comment { text: cleaned.join("\n"), line: start_line });
            continue;
        }
        let (tline, tcol) = (line, col);
        let kind = if c.is_ascii_alphabetic() || c == '_' {
            let mut w = String::new();
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_' || chars[i] == '.')
            {
                w.push(chars[i]);
                advance!();
            }
            Kind::Word(w)
        } else if c.is_ascii_digit()
            || ((c == '-' || c == '+' || c == '.')
                && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit() || *d == '.'))
        {
            let mut n = String::new();
            n.push(c);
            advance!();
            while i < chars.len() {
                let d = chars[i];
                let exp_sign = (d == '-' || d == '+')
                    && n.ends_with(['e', 'E'])
                    && !n.trim_start_matches(['-', '+']).starts_with("0x")
                    && !n.trim_start_matches(['-', '+']).starts_with("0X");
                if d.is_ascii_alphanumeric() || d == '_' || d == '.' || exp_sign {
                    n.push(d);
                    advance!();
                } else {
                    break;
                }
            }
            Kind::Number(n)
        } else if c == '-' || c == '+' {
            // `-inf`, `-nan`: a sign glued to a word
            let mut n = String::new();
            n.push(c);
            advance!();
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                n.push(chars[i]);
                advance!();
            }
            Kind::Number(n)
        } else if "{}[];,=".contains(c) {
            advance!();
            Kind::Punct(c)
        } else if c == '"' {
            let mut s = String::new();
            advance!();
            while i < chars.len() && chars[i] != '"' && chars[i] != '\n' {
                s.push(chars[i]);
                advance!();
            }
            if i < chars.len() && chars[i] == '"' {
                advance!();
            }
            Kind::Quoted(s)
        } else {
            advance!();
            Kind::Other(c)
        };
        out.push(Token { kind, line: tline, col: tcol, comments: std::mem::take(&mut comments) });
    }
    out.push(Token { kind: Kind::Eof, line, col, comments });
    Ok(out)
}

struct Parser<'a> {
    toks: Vec<Token>,
    i: usize,
    file: &'a str,
    package: String,
}

fn is_identifier(s: &str) -> bool {
    let mut cs = s.chars();
    matches!(cs.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && cs.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Parses an integer the way C's `strtoll(s, &end, 0)` reads it: optional sign, then `0x` hex,
/// a leading `0` octal, or decimal.
pub(crate) fn parse_c_integer(text: &str) -> Option<i128> {
    let (neg, body) = match text.as_bytes().first() {
        Some(b'-') => (true, &text[1..]),
        Some(b'+') => (false, &text[1..]),
        _ => (false, text),
    };
    let (radix, digits) = if let Some(h) = body.strip_prefix("0x").or_else(|| body.strip_prefix("0X")) {
        (16, h)
    } else if body.len() > 1 && body.starts_with('0') {
        (8, &body[1..])
    } else {
        (10, body)
    };
    if digits.is_empty() || digits.len() > 40 {
        return None;
    }
    let v = i128::from_str_radix(digits, radix).ok()?;
    Some(if neg { -v } else { v })
}

impl<'a> Parser<'a> {
    fn peek(&self) -> &Token {
        &self.toks[self.i]
    }

    fn next(&mut self) -> Token {
        let t = self.toks[self.i].clone();
        if self.i + 1 < self.toks.len() {
            self.i += 1;
        }
        t
    }

    fn pos_of(&self, t: &Token) -> Pos {
        Pos { file: self.file.to_string(), line: t.line, col: t.col }
    }

    fn error(&self, t: &Token, message: String) -> Error {
        Error::Syntax { pos: self.pos_of(t), message }
    }

    fn expect_punct(&mut self, c: char, context: &str) -> Result<Token, Error> {
        let t = self.next();
        if t.kind == Kind::Punct(c) {
            Ok(t)
        } else {
            Err(self.error(&t, format!("expected `{c}` {context}, found {}", t.kind.describe())))
        }
    }

    fn expect_word(&mut self, what: &str) -> Result<(String, Token), Error> {
        let t = self.next();
        match &t.kind {
            Kind::Word(w) => Ok((w.clone(), t)),
            other => Err(self.error(&t, format!("expected {what}, found {}", other.describe()))),
        }
    }

    /// Comments that precede `t` on earlier lines (a doc comment above a declaration).
    fn leading_comment(t: &Token, prev_line: usize) -> Vec<String> {
        t.comments.iter().filter(|c| c.line > prev_line).map(|c| c.text.clone()).collect()
    }

    /// Comments after the token just consumed that are still on `line` (a trailing comment).
    fn trailing_comment(&self, line: usize) -> Vec<String> {
        self.peek().comments.iter().filter(|c| c.line == line).map(|c| c.text.clone()).collect()
    }

    fn prev_line(&self) -> usize {
        if self.i == 0 {
            0
        } else {
            self.toks[self.i - 1].line
        }
    }

    fn join(parts: Vec<String>) -> Option<String> {
        let parts: Vec<String> = parts.into_iter().filter(|p| !p.is_empty()).collect();
        if parts.is_empty() {
            None
        } else {
            Some(parts.join("\n"))
        }
    }

    fn resolve_type(&self, word: &str) -> TypeRef {
        if let Some(p) = Primitive::from_lcm_name(word) {
            return TypeRef::Primitive(p);
        }
        match word.rsplit_once('.') {
            Some((pkg, name)) => {
                TypeRef::User(QualifiedName { package: pkg.to_string(), name: name.to_string() })
            }
            None => TypeRef::User(QualifiedName { package: self.package.clone(), name: word.to_string() }),
        }
    }

    fn check_type_word(&self, word: &str, t: &Token) -> Result<(), Error> {
        if word.split('.').all(is_identifier) {
            Ok(())
        } else {
            Err(self.error(t, format!("invalid type name `{word}`: expected a primitive or `[package.]type` made of identifiers")))
        }
    }

    fn parse_file(&mut self) -> Result<LcmFile, Error> {
        let mut structs: Vec<Struct> = Vec::new();
        let mut package_seen: Option<Pos> = None;
        loop {
            let prev_line = self.prev_line();
            let t = self.next();
            match &t.kind {
                Kind::Eof => break,
                Kind::Word(w) if w == "package" => {
                    if let Some(first) = &package_seen {
                        return Err(self.error(
                            &t,
                            format!("a second `package` statement (the first is at {first}); one per file"),
                        ));
                    }
                    package_seen = Some(self.pos_of(&t));
                    let (name, nt) = self.expect_word("a package name after `package`")?;
                    if !name.split('.').all(is_identifier) {
                        return Err(self.error(
                            &nt,
                            format!("invalid package name `{name}`: expected identifiers separated by dots"),
                        ));
                    }
                    if !structs.is_empty() {
                        return Err(self.error(&t, "`package` must come before the first struct".to_string()));
                    }
                    self.package = name;
                    self.expect_punct(';', "after the package name")?;
                }
                Kind::Word(w) if w == "struct" => {
                    let doc = Self::join(Self::leading_comment(&t, prev_line));
                    let s = self.parse_struct(&t, doc)?;
                    structs.push(s);
                }
                Kind::Word(w) if w == "enum" => {
                    return Err(self.error(&t, "`enum` is not supported (deprecated in LCM): use an integer member and `const` values".to_string()));
                }
                other => {
                    return Err(
                        self.error(&t, format!("expected `struct` or `package`, found {}", other.describe()))
                    );
                }
            }
        }
        Ok(LcmFile { path: self.file.to_string(), package: self.package.clone(), structs })
    }

    fn parse_struct(&mut self, struct_tok: &Token, doc: Option<String>) -> Result<Struct, Error> {
        let (word, nt) = self.expect_word("a struct name after `struct`")?;
        let name = match word.rsplit_once('.') {
            Some((pkg, n)) => QualifiedName { package: pkg.to_string(), name: n.to_string() },
            None => QualifiedName { package: self.package.clone(), name: word.clone() },
        };
        if !is_identifier(&name.name)
            || !(name.package.is_empty() || name.package.split('.').all(is_identifier))
        {
            return Err(self.error(
                &nt,
                format!(
                    "invalid struct name `{word}`: must start with [a-zA-Z_] and contain only [a-zA-Z0-9_]"
                ),
            ));
        }
        self.expect_punct('{', &format!("after `struct {word}`"))?;
        let mut s = Struct {
            name,
            members: Vec::new(),
            constants: Vec::new(),
            comment: doc,
            pos: self.pos_of(struct_tok),
        };
        loop {
            let prev_line = self.prev_line();
            let t = self.next();
            match &t.kind {
                Kind::Punct('}') => break,
                Kind::Word(w) if w == "const" => self.parse_const(&mut s, &t, prev_line)?,
                Kind::Word(w) => {
                    let w = w.clone();
                    self.parse_members(&mut s, &w, &t, prev_line)?;
                }
                Kind::Eof => {
                    return Err(self.error(
                        &t,
                        format!("expected `}}` closing struct `{}`, found end of file", s.name.name),
                    ))
                }
                other => {
                    return Err(self.error(
                        &t,
                        format!(
                            "expected a member type, `const` or `}}` in struct `{}`, found {}",
                            s.name.name,
                            other.describe()
                        ),
                    ))
                }
            }
        }
        Ok(s)
    }

    fn check_new_name(&self, s: &Struct, name: &str, t: &Token) -> Result<(), Error> {
        if !is_identifier(name) {
            return Err(self.error(
                t,
                format!("invalid name `{name}`: must start with [a-zA-Z_] and contain only [a-zA-Z0-9_]"),
            ));
        }
        if let Some(m) = s.members.iter().find(|m| m.name == name) {
            return Err(self.error(
                t,
                format!("duplicate name `{name}` in struct `{}` (first declared at {})", s.name.name, m.pos),
            ));
        }
        if let Some(c) = s.constants.iter().find(|c| c.name == name) {
            return Err(self.error(
                t,
                format!("duplicate name `{name}` in struct `{}` (first declared at {})", s.name.name, c.pos),
            ));
        }
        Ok(())
    }

    fn parse_const(&mut self, s: &mut Struct, const_tok: &Token, prev_line: usize) -> Result<(), Error> {
        let doc = Self::leading_comment(const_tok, prev_line);
        let (tyword, tt) = self.expect_word("a type after `const`")?;
        let ty = match Primitive::from_lcm_name(&tyword) {
            Some(p) if p.is_const_type() => p,
            _ => {
                return Err(self.error(
                    &tt,
                    format!("invalid type `{tyword}` for a const: expected int8_t, int16_t, int32_t, int64_t, float or double"),
                ))
            }
        };
        let first = s.constants.len();
        loop {
            let (name, nt) = match &self.peek().kind {
                Kind::Word(_) => self.expect_word("a constant name")?,
                _ => {
                    let t = self.next();
                    return Err(
                        self.error(&t, format!("expected a constant name, found {}", t.kind.describe()))
                    );
                }
            };
            self.check_new_name(s, &name, &nt)?;
            self.expect_punct('=', &format!("after constant `{name}`"))?;
            let vt = self.next();
            let text = match &vt.kind {
                Kind::Number(n) | Kind::Word(n) => n.clone(),
                other => {
                    return Err(self.error(
                        &vt,
                        format!("expected a value for constant `{name}`, found {}", other.describe()),
                    ))
                }
            };
            let value = self.const_value(ty, &text, &vt)?;
            s.constants.push(Const { name, ty, value, text, comment: None, pos: self.pos_of(&nt) });
            let sep = self.next();
            match sep.kind {
                Kind::Punct(',') => continue,
                Kind::Punct(';') => {
                    let mut parts = doc.clone();
                    parts.extend(self.trailing_comment(sep.line));
                    let comment = Self::join(parts);
                    for c in &mut s.constants[first..] {
                        c.comment = comment.clone();
                    }
                    return Ok(());
                }
                ref other => {
                    return Err(self.error(
                        &sep,
                        format!(
                            "expected `,` or `;` after the value of constant, found {}",
                            other.describe()
                        ),
                    ))
                }
            }
        }
    }

    fn const_value(&self, ty: Primitive, text: &str, t: &Token) -> Result<ConstValue, Error> {
        match ty {
            Primitive::Float | Primitive::Double => {
                let v: f64 = text
                    .parse()
                    .map_err(|_| self.error(t, format!("expected a floating-point value, found `{text}`")))?;
                if ty == Primitive::Float && v.is_finite() && v.abs() > f32::MAX as f64 {
                    return Err(self.error(t, format!("value `{text}` out of range for float")));
                }
                Ok(ConstValue::Float(v))
            }
            _ => {
                let v = parse_c_integer(text)
                    .ok_or_else(|| self.error(t, format!("expected an integer value, found `{text}`")))?;
                let (lo, hi): (i128, i128) = match ty {
                    Primitive::Int8 => (i8::MIN as i128, i8::MAX as i128),
                    Primitive::Int16 => (i16::MIN as i128, i16::MAX as i128),
                    Primitive::Int32 => (i32::MIN as i128, i32::MAX as i128),
                    _ => (i64::MIN as i128, i64::MAX as i128),
                };
                if v < lo || v > hi {
                    return Err(self.error(
                        t,
                        format!("integer value `{text}` out of bounds for {} ({lo}..={hi})", ty.lcm_name()),
                    ));
                }
                Ok(ConstValue::Int(v as i64))
            }
        }
    }

    fn parse_members(
        &mut self,
        s: &mut Struct,
        tyword: &str,
        type_tok: &Token,
        prev_line: usize,
    ) -> Result<(), Error> {
        self.check_type_word(tyword, type_tok)?;
        let ty = self.resolve_type(tyword);
        let doc = Self::leading_comment(type_tok, prev_line);
        let first = s.members.len();
        loop {
            let nt = self.next();
            let name = match &nt.kind {
                Kind::Word(w) => w.clone(),
                other => {
                    return Err(self.error(
                        &nt,
                        format!("expected a member name after type `{tyword}`, found {}", other.describe()),
                    ))
                }
            };
            self.check_new_name(s, &name, &nt)?;
            let mut dims = Vec::new();
            while self.peek().kind == Kind::Punct('[') {
                self.next();
                let dt = self.next();
                let dim = match &dt.kind {
                    Kind::Number(text) => {
                        let v = parse_c_integer(text)
                            .ok_or_else(|| self.error(&dt, format!("invalid array size `{text}`: expected a positive integer or an earlier integer member")))?;
                        if v <= 0 {
                            return Err(self.error(&dt, format!("array size `{text}` must be > 0")));
                        }
                        let size = usize::try_from(v).ok().filter(|n| *n <= i32::MAX as usize).ok_or_else(|| {
                            self.error(&dt, format!("array size `{text}` is larger than LCM supports"))
                        })?;
                        Dim::Fixed { size, text: text.clone() }
                    }
                    Kind::Word(w) => {
                        let len = s.members.iter().find(|m| &m.name == w).ok_or_else(|| {
                            self.error(&dt, format!("unknown array length `{w}`: a variable dimension must name an integer member declared earlier in `{}`", s.name.name))
                        })?;
                        match len.ty {
                            TypeRef::Primitive(p) if p.is_dimension_type() => {}
                            _ => {
                                return Err(self.error(&dt, format!("array length `{w}` must be an integer member (int8_t, int16_t, int32_t or int64_t), not {}", len.ty.lcm_name())))
                            }
                        }
                        if !len.dims.is_empty() {
                            return Err(self.error(&dt, format!("array length `{w}` must not itself be an array")));
                        }
                        Dim::Variable { member: w.clone() }
                    }
                    other => {
                        return Err(self.error(&dt, format!("expected an array size (a positive integer or an earlier integer member), found {}", other.describe())))
                    }
                };
                self.expect_punct(']', &format!("after the array size of `{name}`"))?;
                dims.push(dim);
            }
            s.members.push(Member {
                name: name.clone(),
                ty: ty.clone(),
                dims,
                comment: None,
                pos: self.pos_of(&nt),
            });
            let sep = self.next();
            match sep.kind {
                Kind::Punct(',') => continue,
                Kind::Punct(';') => {
                    let mut parts = doc.clone();
                    parts.extend(self.trailing_comment(sep.line));
                    let comment = Self::join(parts);
                    for m in &mut s.members[first..] {
                        m.comment = comment.clone();
                    }
                    return Ok(());
                }
                ref other => {
                    return Err(self.error(
                        &sep,
                        format!("expected `;` or `,` after member `{name}`, found {}", other.describe()),
                    ))
                }
            }
        }
    }
}

/// Parses the text of one `.lcm` file; `file` names it in error messages.
pub fn parse_str(src: &str, file: &str) -> Result<LcmFile, Error> {
    let toks = lex(src, file)?;
    let mut p = Parser { toks, i: 0, file, package: String::new() };
    p.parse_file()
}
