//! Finding the places in a pipeline's text that an error is about.
//!
//! RON's parser reports positions for syntax and type errors, but the checks that come after
//! parsing (unknown ports, cycles, bad settings) know only names. This module maps a name back to
//! its first occurrence in the text, so that every error can carry `file:line:column`.

use crate::error::Location;

/// The text of a pipeline file, for looking up positions.
#[derive(Debug, Clone)]
pub(crate) struct SourceText<'a> {
    text: &'a str,
}

impl<'a> SourceText<'a> {
    pub(crate) fn new(text: &'a str) -> Self {
        Self { text }
    }

    /// The byte offset of the first `"key"` followed by `:` at or after `from`, skipping
    /// comments.
    pub(crate) fn find_map_key(&self, from: usize, key: &str) -> Option<usize> {
        let quoted = format!("\"{key}\"");
        self.find_token(from, &quoted, |_, rest| rest.trim_start().starts_with(':'))
    }

    /// The byte offset of the first field name `name` followed by `:` at or after `from`.
    pub(crate) fn find_field(&self, from: usize, name: &str) -> Option<usize> {
        let is_word = |c: char| c.is_alphanumeric() || c == '_';
        self.find_token(from, name, |at, rest| {
            !self.text[..at].ends_with(is_word) && rest.trim_start().starts_with(':')
        })
    }

    /// The byte offset of the first string literal `"value"` at or after `from`.
    pub(crate) fn find_string(&self, from: usize, value: &str) -> Option<usize> {
        let quoted = format!("\"{value}\"");
        self.find_token(from, &quoted, |_, _| true)
    }

    fn find_token(
        &self,
        from: usize,
        token: &str,
        accept: impl Fn(usize, &str) -> bool,
    ) -> Option<usize> {
        let mut at = from.min(self.text.len());
        while let Some(rel) = self.text[at..].find(token) {
            let pos = at + rel;
            let after = &self.text[pos + token.len()..];
            if !self.in_comment(pos) && accept(pos, after) {
                return Some(pos);
            }
            at = pos + token.len();
        }
        None
    }

    /// Whether `pos` lies inside a `//` line comment (block comments are rare in pipelines and
    /// are not tracked).
    fn in_comment(&self, pos: usize) -> bool {
        let line_start = self.text[..pos].rfind('\n').map_or(0, |i| i + 1);
        let line = &self.text[line_start..pos];
        let mut in_string = false;
        let mut prev = '\0';
        let mut chars = line.chars().peekable();
        while let Some(c) = chars.next() {
            match c {
                '"' if prev != '\\' => in_string = !in_string,
                '/' if !in_string && chars.peek() == Some(&'/') => return true,
                _ => {}
            }
            prev = c;
        }
        false
    }

    /// The 1-based line and column of a byte offset.
    pub(crate) fn location(&self, offset: usize) -> Location {
        let before = &self.text[..offset.min(self.text.len())];
        let line = before.matches('\n').count() + 1;
        let col = before.rfind('\n').map_or(before.len(), |i| before.len() - i - 1) + 1;
        Location { line, col }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_keys_fields_and_strings_outside_comments() {
        let text = "// \"cam\": not here\nnodes: {\n  \"cam\": (kind: Camera(), inputs: { \"params\": \"net.params\" }),\n}";
        let src = SourceText::new(text);
        let cam = src.find_map_key(0, "cam").unwrap();
        assert_eq!(src.location(cam), Location { line: 3, col: 3 });
        let kind = src.find_field(cam, "kind").unwrap();
        assert_eq!(src.location(kind), Location { line: 3, col: 11 });
        let edge = src.find_string(cam, "net.params").unwrap();
        assert_eq!(&text[edge..edge + 12], "\"net.params\"");
        assert_eq!(src.find_map_key(0, "missing"), None);
    }

    #[test]
    fn field_names_match_whole_words_only() {
        let src = SourceText::new("(max_weight: 1.0, weight: 2.0)");
        assert_eq!(src.find_field(0, "weight"), Some(18));
    }
}
