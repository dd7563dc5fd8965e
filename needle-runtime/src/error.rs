//! The errors of reading a model or cost from text.

use std::fmt;

/// One mistake in a model's or cost's text, where it is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Diagnostic {
    /// What is wrong, in the derive macro's words.
    pub message: String,
    /// The line of the offending token, from 1, in the text that was read (for a model
    /// built from parts, in the expression named by `location`).
    pub line: usize,
    /// Its column, from 1, counted in characters.
    pub column: usize,
    /// The offending text.
    pub text: String,
    /// Which part of a model built from parts the mistake is in (`drift of omega`),
    /// empty for a model read from one text.
    pub location: String,
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if !self.location.is_empty() {
            write!(f, "in the {}: ", self.location)?;
        }
        write!(f, "{}:{}: {}", self.line, self.column, self.message)?;
        if !self.text.is_empty() {
            write!(f, " (at `{}`)", self.text)?;
        }
        Ok(())
    }
}

/// Why a model or cost could not be read from text.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Error {
    /// The text does not parse or does not resolve: every mistake found, each with its
    /// line, column and text, in the order of the text.
    #[error("{}", describe(.0))]
    Syntax(Vec<Diagnostic>),
    /// The text declares another number of states or inputs than the Rust type it is
    /// read into.
    #[error("the text declares {found} {what}s ({names}), but the type has {expected}")]
    Dimension {
        /// `state` or `input`.
        what: &'static str,
        /// The type's count.
        expected: usize,
        /// The text's count.
        found: usize,
        /// The text's names.
        names: String,
    },
    /// A parameter an expression uses has no value.
    #[error("parameter `{name}` is used but has no value; give it one")]
    MissingParameter {
        /// The parameter.
        name: String,
    },
    /// A value is given for a name that is not a parameter of the text's struct.
    #[error("`{name}` is given a value but is not a parameter; the parameters are: {parameters}")]
    UnknownParameter {
        /// The name given.
        name: String,
        /// The struct's fields.
        parameters: String,
    },
    /// A parameter's value is NaN or infinite.
    #[error("parameter `{name}` is {value}, not a finite number")]
    NonFiniteParameter {
        /// The parameter.
        name: String,
        /// Its value.
        value: f64,
    },
}

fn describe(diagnostics: &[Diagnostic]) -> String {
    match diagnostics {
        [] => "the text could not be read".to_owned(),
        [one] => one.to_string(),
        [first, rest @ ..] => format!(
            "{first} (and {} more: {})",
            rest.len(),
            rest.iter()
                .map(Diagnostic::to_string)
                .collect::<Vec<_>>()
                .join("; ")
        ),
    }
}

impl Error {
    /// The first mistake of a [`Syntax`](Self::Syntax) error.
    pub fn first_diagnostic(&self) -> Option<&Diagnostic> {
        match self {
            Error::Syntax(d) => d.first(),
            _ => None,
        }
    }
}
