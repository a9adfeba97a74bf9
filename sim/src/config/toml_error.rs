//! Turns a TOML error into [`Error::Toml`] with file, line, column and key.

use crate::Error;

pub(super) fn to_error(e: &toml::de::Error, text: &str, file: &str) -> Error {
    let message = e.message().trim().to_string();
    let start = e.span().map_or(0, |s| s.start).min(text.len());
    let (line, column) = worldmodel::line_column(text, start);
    let key = key_from_message(&message).unwrap_or_else(|| key_at(text, e.span()));
    Error::Toml {
        file: file.to_string(),
        line,
        column,
        key,
        message,
    }
}

/// `unknown field `x``, `missing field `x``: the field named in backticks.
fn key_from_message(message: &str) -> Option<String> {
    if !(message.starts_with("unknown field") || message.starts_with("missing field")) {
        return None;
    }
    let rest = message.split_once('`')?.1;
    Some(rest.split_once('`')?.0.to_string())
}

/// The key written on the line of the span: the text before `=`, or the spanned text.
fn key_at(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    let Some(span) = span else {
        return String::from("?");
    };
    let start = span.start.min(text.len());
    let line_start = text
        .get(..start)
        .and_then(|s| s.rfind('\n'))
        .map_or(0, |i| i + 1);
    let line_end = text
        .get(start..)
        .and_then(|s| s.find('\n'))
        .map_or(text.len(), |i| start + i);
    let line = text.get(line_start..line_end).unwrap_or("");
    let col = start - line_start;
    // The last `key =` left of the span on this line (handles inline tables).
    let left = line.get(..col).unwrap_or("");
    if let Some(eq) = left.rfind('=') {
        let key_part = left.get(..eq).unwrap_or("");
        let key = key_part
            .rsplit(['{', ','])
            .next()
            .unwrap_or(key_part)
            .trim();
        if !key.is_empty() {
            return key.to_string();
        }
    }
    text.get(span.start.min(text.len())..span.end.min(text.len()))
        .unwrap_or("?")
        .trim()
        .to_string()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;

    #[test]
    fn key_is_found_left_of_an_inline_value() {
        let text = "[sim]\nx = { a = 1, rate_hz = \"fast\" }\n";
        let start = text.find("\"fast\"").unwrap_or(0);
        assert_eq!(key_at(text, Some(start..start + 6)), "rate_hz");
    }
}
