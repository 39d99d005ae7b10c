//! [`Answer`]: what a person said about an ordered pair of options `(a, b)`: which one
//! they preferred, or none ([`Outcome`]), and how sure they were ([`Level`]). It is the
//! one form an answer takes from whoever gives it (a simulated person, a participant's
//! web page as `"a" | "b" | "tie"` and `1..4`, a controller) through the active-learning
//! loop to the model ([`PreferenceModel::add_answer`](crate::PreferenceModel::add_answer)).

use crate::error::{Result, UuplError};
use crate::levels::Level;

/// Which option of the ordered pair `(a, b)` the person preferred.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Outcome {
    /// `a` is preferred.
    First,
    /// `b` is preferred.
    Second,
    /// No preference (only for likelihoods with
    /// [`Likelihood::allows_ties`](crate::Likelihood::allows_ties)).
    Tie,
}

/// An answer about the ordered pair `(a, b)`: the outcome and its confidence level.
///
/// ```
/// use uupl_core::{Answer, Level, Outcome};
/// let a = Answer::from_choice("b", 2)?;
/// assert_eq!(a, Answer { outcome: Outcome::Second, level: Level::Confident });
/// assert_eq!(a.choice(), "b");
/// assert_eq!(a.swapped().outcome, Outcome::First); // the same answer about (b, a)
/// assert!(Answer::from_choice("c", 2).is_err());
/// assert!(Answer::from_choice("a", 5).is_err());
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Answer {
    /// Which option was preferred, or none.
    pub outcome: Outcome,
    /// How sure the person was.
    pub level: Level,
}

impl Answer {
    /// The choice names an answer is written with (web pages, files, the bindings).
    pub const CHOICES: [&'static str; 3] = ["a", "b", "tie"];

    /// `a` preferred at `level`.
    #[must_use]
    pub fn first(level: Level) -> Self {
        Self {
            outcome: Outcome::First,
            level,
        }
    }

    /// `b` preferred at `level`.
    #[must_use]
    pub fn second(level: Level) -> Self {
        Self {
            outcome: Outcome::Second,
            level,
        }
    }

    /// No preference, at `level`.
    #[must_use]
    pub fn no_preference(level: Level) -> Self {
        Self {
            outcome: Outcome::Tie,
            level,
        }
    }

    /// The answer given as a choice `"a"`, `"b"` or `"tie"` and a level number `1..=4`;
    /// an error names what is wrong.
    pub fn from_choice(choice: &str, level: i64) -> Result<Self> {
        let outcome = match choice {
            "a" => Outcome::First,
            "b" => Outcome::Second,
            "tie" => Outcome::Tie,
            other => {
                return Err(UuplError::InvalidParameter {
                    name: "choice",
                    reason: format!("must be \"a\", \"b\" or \"tie\", got {other:?}"),
                })
            }
        };
        Ok(Self {
            outcome,
            level: Level::from_number(level)?,
        })
    }

    /// The choice name of the outcome: `"a"`, `"b"` or `"tie"`.
    #[must_use]
    pub fn choice(&self) -> &'static str {
        match self.outcome {
            Outcome::First => "a",
            Outcome::Second => "b",
            Outcome::Tie => "tie",
        }
    }

    /// The same answer about the pair in the other order, `(b, a)`.
    #[must_use]
    pub fn swapped(self) -> Self {
        let outcome = match self.outcome {
            Outcome::First => Outcome::Second,
            Outcome::Second => Outcome::First,
            Outcome::Tie => Outcome::Tie,
        };
        Self { outcome, ..self }
    }
}
