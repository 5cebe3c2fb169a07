//! The action layout: which action dimensions are translation, rotation and gripper.
//!
//! A layout is written as space-separated groups in action order: `xyz` (three translation
//! dimensions, required), `rpy` (three rotation dimensions, optional) and `g` (the gripper,
//! optional). `xyz rpy g` is the 7-D end-effector delta of LIBERO and DROID; `xyz g` is
//! MetaWorld's 4-D action.
//!
//! ```
//! use actionmap_core::ActionLayout;
//! let l: ActionLayout = "xyz rpy g".parse()?;
//! assert_eq!((l.dim(), l.trans(), l.rot(), l.grip()), (7, [0, 1, 2], Some([3, 4, 5]), Some(6)));
//! let m: ActionLayout = "xyz g".parse()?;
//! assert_eq!((m.dim(), m.rot(), m.grip()), (4, None, Some(3)));
//! assert_eq!(m.to_string(), "xyz g");
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use core::fmt::{self, Write};
use core::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Largest action dimension (`xyz rpy g`).
pub const MAX_DIM: usize = 7;

/// Where translation, rotation and gripper sit in the action vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActionLayout {
    dim: u8,
    trans: [u8; 3],
    rot: Option<[u8; 3]>,
    grip: Option<u8>,
}

impl ActionLayout {
    /// `xyz rpy g`, the 7-D layout of LIBERO / OpenVLA-OFT.
    pub const XYZ_RPY_G: ActionLayout = ActionLayout {
        dim: 7,
        trans: [0, 1, 2],
        rot: Some([3, 4, 5]),
        grip: Some(6),
    };
    /// `xyz g`, the 4-D layout of MetaWorld.
    pub const XYZ_G: ActionLayout = ActionLayout {
        dim: 4,
        trans: [0, 1, 2],
        rot: None,
        grip: Some(3),
    };

    /// Number of action dimensions.
    pub fn dim(&self) -> usize {
        usize::from(self.dim)
    }

    /// Indices of the translation dimensions.
    pub fn trans(&self) -> [usize; 3] {
        self.trans.map(usize::from)
    }

    /// Indices of the rotation dimensions, if the layout has a rotation branch.
    pub fn rot(&self) -> Option<[usize; 3]> {
        self.rot.map(|r| r.map(usize::from))
    }

    /// Index of the gripper dimension, if any.
    pub fn grip(&self) -> Option<usize> {
        self.grip.map(usize::from)
    }

    /// Re-checks the invariants (used on deserialized headers): a layout is valid exactly when
    /// it is what its text form parses to, so headers only hold layouts `FromStr` can produce.
    pub fn validate(&self) -> Result<()> {
        let mut text: heapless::String<16> = heapless::String::new();
        write!(text, "{self}").map_err(|_| Error::LayoutText)?;
        match text.parse::<ActionLayout>() {
            Ok(l) if l == *self => Ok(()),
            _ => Err(Error::LayoutText),
        }
    }
}

impl FromStr for ActionLayout {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let mut dim = 0u8;
        let (mut trans, mut rot, mut grip) = (None, None, None);
        for group in s.split_whitespace() {
            let slot = match group {
                "xyz" => &mut trans,
                "rpy" => &mut rot,
                "g" => {
                    if grip.replace(dim).is_some() {
                        return Err(Error::LayoutText);
                    }
                    dim += 1;
                    continue;
                }
                _ => return Err(Error::LayoutText),
            };
            if slot.replace([dim, dim + 1, dim + 2]).is_some() {
                return Err(Error::LayoutText);
            }
            dim += 3;
        }
        let trans = trans.ok_or(Error::LayoutText)?;
        Ok(ActionLayout {
            dim,
            trans,
            rot,
            grip,
        })
    }
}

impl fmt::Display for ActionLayout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut groups: [(u8, &str); 3] = [(self.trans[0], "xyz"), (u8::MAX, ""), (u8::MAX, "")];
        if let Some(r) = self.rot {
            groups[1] = (r[0], "rpy");
        }
        if let Some(g) = self.grip {
            groups[2] = (g, "g");
        }
        groups.sort_unstable();
        let mut first = true;
        for (_, name) in groups.iter().filter(|(_, n)| !n.is_empty()) {
            if !first {
                f.write_str(" ")?;
            }
            f.write_str(name)?;
            first = false;
        }
        Ok(())
    }
}
