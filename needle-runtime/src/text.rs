//! Reading the derive's attribute text outside a proc macro: `syn` over proc-macro2's
//! fallback, whose spans know their line and column, so that every mistake is reported
//! where it is, with the derive macro's own message.

use crate::error::{Diagnostic, Error};
use syn::DeriveInput;
use syn::parse::{ParseStream, Parser};

/// Where one line of a text that was assembled from parts came from.
#[derive(Clone, Debug, Default)]
pub(crate) struct LineOrigin {
    /// The part (`drift of omega`), empty for a text read as written.
    pub location: String,
    /// How many characters of the line precede the part's own text.
    pub offset: usize,
}

/// A text to read, with the origin of each of its lines.
#[derive(Clone, Debug, Default)]
pub(crate) struct Source {
    pub text: String,
    /// One per line; empty for a text read as written (lines are the user's).
    pub origins: Vec<LineOrigin>,
}

impl Source {
    /// A text as the user wrote it.
    pub fn written(text: &str) -> Self {
        Source {
            text: text.to_owned(),
            origins: Vec::new(),
        }
    }

    /// The text of a model or cost built from parts, up to its own attributes: the
    /// state and input lists, then each define on its own line.
    pub fn declarations(states: &[&str], inputs: &[&str], defines: &[(&str, &str)]) -> Self {
        let mut source = Source::default();
        source.line(&format!("#[state({})]", states.join(", ")), "states");
        source.line(&format!("#[input({})]", inputs.join(", ")), "inputs");
        for (name, expr) in defines {
            source.part(
                &format!("#[define({name} = "),
                expr,
                ")]",
                &format!("define of {name}"),
            );
        }
        source
    }

    /// Appends a line that the user wrote no part of.
    pub fn line(&mut self, line: &str, location: &str) {
        self.text.push_str(line);
        self.text.push('\n');
        self.origins.push(LineOrigin {
            location: location.to_owned(),
            offset: 0,
        });
    }

    /// Appends `prefix`, the user's `part` (on one line) and `suffix` as one line.
    pub fn part(&mut self, prefix: &str, part: &str, suffix: &str, location: &str) {
        let part = part.replace(['\n', '\r'], " ");
        self.text.push_str(prefix);
        self.text.push_str(&part);
        self.text.push_str(suffix);
        self.text.push('\n');
        self.origins.push(LineOrigin {
            location: location.to_owned(),
            offset: prefix.chars().count(),
        });
    }

    /// The diagnostics of `errors` (each message of each, in order), located in this
    /// text.
    pub fn diagnostics(&self, errors: Vec<syn::Error>) -> Vec<Diagnostic> {
        let lines: Vec<&str> = self.text.lines().collect();
        let mut out = Vec::new();
        for error in errors {
            for message in error {
                out.push(self.locate(&lines, &message));
            }
        }
        out.sort_by_key(|d| (d.location.is_empty(), d.line, d.column));
        out.dedup();
        out
    }

    fn locate(&self, lines: &[&str], error: &syn::Error) -> Diagnostic {
        let span = error.span();
        let (start, end) = (span.start(), span.end());
        let written_lines = if self.origins.is_empty() {
            lines.len()
        } else {
            self.origins.len()
        };
        let message = error.to_string();
        if start.line == 0 || start.line > written_lines.max(1) {
            // A message about the whole model (a missing attribute), or a token of the
            // struct the reader appended.
            return Diagnostic {
                message,
                line: written_lines.max(1),
                column: 1,
                text: String::new(),
                location: String::new(),
            };
        }
        let line: Vec<char> = lines
            .get(start.line - 1)
            .map(|l| l.chars().collect())
            .unwrap_or_default();
        let from = start.column.min(line.len());
        let to = if end.line == start.line && end.column > start.column {
            end.column.min(line.len())
        } else {
            // The token at the start.
            let word = line[from..]
                .iter()
                .take_while(|c| c.is_alphanumeric() || **c == '_' || **c == '.')
                .count();
            from + word.max(usize::from(from < line.len()))
        };
        let text: String = line[from..to].iter().collect();
        match self.origins.get(start.line - 1) {
            Some(origin) if !self.origins.is_empty() => Diagnostic {
                message,
                line: 1,
                column: from.saturating_sub(origin.offset) + 1,
                text,
                location: origin.location.clone(),
            },
            _ => Diagnostic {
                message,
                line: start.line,
                column: from + 1,
                text,
                location: String::new(),
            },
        }
    }
}

/// The derive input `source` holds: attributes on a struct, as a Rust user writes them,
/// or the attributes alone, to which the reader appends a struct whose fields are the
/// given parameters (`f64` each).
pub(crate) fn derive_input(
    source: &mut Source,
    parameters: &[(String, f64)],
) -> Result<DeriveInput, Error> {
    let attributes_only = (|input: ParseStream| {
        input.call(syn::Attribute::parse_outer)?;
        Ok(input.is_empty())
    })
    .parse_str(&source.text)
    .unwrap_or(false);
    if attributes_only {
        let fields: Vec<String> = parameters
            .iter()
            .map(|(n, _)| format!("{n}: f64"))
            .collect();
        source.text.push_str(&format!(
            "\nstruct RuntimeModel {{ {} }}\n",
            fields.join(", ")
        ));
    }
    syn::parse_str::<DeriveInput>(&source.text)
        .map_err(|e| Error::Syntax(source.diagnostics(vec![e])))
}

/// The struct's named fields, the parameters its expressions may use.
pub(crate) fn struct_fields(input: &DeriveInput) -> Vec<String> {
    match &input.data {
        syn::Data::Struct(data) => data
            .fields
            .iter()
            .filter_map(|f| f.ident.as_ref().map(ToString::to_string))
            .collect(),
        _ => Vec::new(),
    }
}

/// Checks the parameters given against the struct's fields: each a field, each finite.
pub(crate) fn check_parameters(
    input: &DeriveInput,
    parameters: &[(String, f64)],
) -> Result<(), Error> {
    let fields = struct_fields(input);
    for (name, value) in parameters {
        if !fields.iter().any(|f| f == name) {
            return Err(Error::UnknownParameter {
                name: name.clone(),
                parameters: if fields.is_empty() {
                    "(none)".to_owned()
                } else {
                    fields.join(", ")
                },
            });
        }
        if !value.is_finite() {
            return Err(Error::NonFiniteParameter {
                name: name.clone(),
                value: *value,
            });
        }
    }
    Ok(())
}

/// Looks parameters up by name, remembering the first one asked for that has no value.
pub(crate) struct ParameterValues<'a> {
    parameters: &'a [(String, f64)],
    missing: std::cell::RefCell<Option<String>>,
}

impl<'a> ParameterValues<'a> {
    pub fn new(parameters: &'a [(String, f64)]) -> Self {
        ParameterValues {
            parameters,
            missing: std::cell::RefCell::new(None),
        }
    }

    /// The value of `name` (NaN, and remembered, if it has none).
    pub fn get(&self, name: &str) -> f64 {
        match self.parameters.iter().find(|(n, _)| n == name) {
            Some((_, v)) => *v,
            None => {
                self.missing
                    .borrow_mut()
                    .get_or_insert_with(|| name.to_owned());
                f64::NAN
            }
        }
    }

    /// An error for the first parameter used without a value.
    pub fn check(self) -> Result<(), Error> {
        match self.missing.into_inner() {
            Some(name) => Err(Error::MissingParameter { name }),
            None => Ok(()),
        }
    }
}

/// Parameters with owned names.
pub(crate) fn owned(parameters: &[(&str, f64)]) -> Vec<(String, f64)> {
    parameters
        .iter()
        .map(|(n, v)| ((*n).to_owned(), *v))
        .collect()
}

/// Names joined for a message.
pub(crate) fn join(names: &[String]) -> String {
    names.join(", ")
}
