//! A name typed for one of a few choices ([`UnknownChoice`]), and the `named_choice!` macro that
//! gives an enum its `name()`, `Display` and case-insensitive `FromStr`.

use thiserror::Error;

/// A name typed for one of a few choices (`--split`, `--set`) that is none of them.
#[derive(Debug, Error)]
#[error("unknown {what} {given:?}: use {}", .choices.join(" or "))]
pub struct UnknownChoice {
    /// What was being chosen.
    pub what: &'static str,
    /// What was typed.
    pub given: String,
    /// The names there are.
    pub choices: Vec<&'static str>,
}

/// `name()`, `Display` and case-insensitive `FromStr` for a `Copy + PartialEq` enum with a
/// `NAMES: [(&str, Self); N]` table.
macro_rules! named_choice {
    ($ty:ty, $what:literal) => {
        impl $ty {
            /// The name a user types for it.
            pub fn name(self) -> &'static str {
                Self::NAMES.iter().find(|(_, v)| *v == self).map_or("?", |(n, _)| n)
            }
        }

        impl ::std::fmt::Display for $ty {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl ::std::str::FromStr for $ty {
            type Err = $crate::eval::dataset::UnknownChoice;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                let found =
                    Self::NAMES.iter().find(|(n, _)| n.eq_ignore_ascii_case(s)).map(|(_, v)| *v);
                found.ok_or_else(|| $crate::eval::dataset::UnknownChoice {
                    what: $what,
                    given: s.chars().take(64).collect(),
                    choices: Self::NAMES.iter().map(|(n, _)| *n).collect(),
                })
            }
        }
    };
}

pub(super) use named_choice;
