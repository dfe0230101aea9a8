//! Which of Baxter's two arms: names, joint names and parsing from text.
//!
//! A leaf module (it imports nothing else of the crate), so the error type and the model can both
//! name an [`Arm`] without importing each other.
//!
//! ```
//! use robot::Arm;
//! let arm: Arm = "Left".parse().unwrap();
//! assert_eq!(arm.joint_names()[6], "left_w2");
//! assert!("middle".parse::<Arm>().unwrap_err().to_string().contains("left or right"));
//! ```

use std::fmt;
use std::str::FromStr;

/// Degrees of freedom of one Baxter arm.
pub const DOF: usize = 7;

/// Joint name suffixes in chain order (the joint names are `left_s0`, …, `right_w2`).
pub const JOINT_SUFFIXES: [&str; DOF] = ["s0", "s1", "e0", "e1", "w0", "w1", "w2"];

/// Which arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Arm {
    Left,
    Right,
}

impl Arm {
    /// Both arms, left first.
    pub const BOTH: [Arm; 2] = [Arm::Left, Arm::Right];

    /// The URDF name prefix, `left` or `right`.
    pub fn name(self) -> &'static str {
        match self {
            Arm::Left => "left",
            Arm::Right => "right",
        }
    }

    /// The full joint names of this arm in chain order.
    pub fn joint_names(self) -> [String; DOF] {
        JOINT_SUFFIXES.map(|s| format!("{}_{s}", self.name()))
    }

    /// The URDF link of the gripper frame (`left_gripper`).
    pub fn gripper_link(self) -> String {
        format!("{}_gripper", self.name())
    }
}

impl fmt::Display for Arm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An arm name other than left / right (case and surrounding spaces do not matter).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown arm {0:?}: use left or right")]
pub struct UnknownArm(pub String);

impl FromStr for Arm {
    type Err = UnknownArm;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "left" => Ok(Arm::Left),
            "right" => Ok(Arm::Right),
            _ => Err(UnknownArm(s.to_string())),
        }
    }
}
