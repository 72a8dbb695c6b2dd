//! Byte-level helpers for the text formats: lines, tokens, numbers. No UTF-8 needed except
//! inside the tokens that are parsed as numbers.

/// Lines of `bytes` without their `\n` / `\r\n`, numbered from 1.
pub(crate) fn lines(bytes: &[u8]) -> impl Iterator<Item = (usize, &[u8])> {
    bytes.split(|&b| b == b'\n').map(|l| l.strip_suffix(b"\r").unwrap_or(l)).enumerate().map(|(i, l)| (i + 1, l))
}

/// Whitespace-separated tokens of one line.
pub(crate) fn tokens(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty())
}

/// The line up to a `#` comment.
pub(crate) fn strip_comment(line: &[u8]) -> &[u8] {
    match line.iter().position(|&b| b == b'#') {
        Some(i) => &line[..i],
        None => line,
    }
}

pub(crate) fn parse_f64(token: &[u8]) -> Option<f64> {
    std::str::from_utf8(token).ok()?.parse().ok()
}

pub(crate) fn parse_i64(token: &[u8]) -> Option<i64> {
    std::str::from_utf8(token).ok()?.parse().ok()
}

/// A token for an error message (bounded, lossy).
pub(crate) fn show(token: &[u8]) -> String {
    let s = String::from_utf8_lossy(&token[..token.len().min(40)]).into_owned();
    if token.len() > 40 { s + "..." } else { s }
}

/// A stream of whitespace-separated tokens over several lines, knowing each token's line.
pub(crate) struct Tokens<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> Tokens<'a> {
    /// `first_line` is the line number of `bytes[0]` in the file.
    pub(crate) fn new(bytes: &'a [u8], first_line: usize) -> Self {
        Tokens { bytes, pos: 0, line: first_line }
    }

    /// The next token and its line number.
    pub(crate) fn next_token(&mut self) -> Option<(&'a [u8], usize)> {
        while let Some(&b) = self.bytes.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        let start = self.pos;
        while self.bytes.get(self.pos).is_some_and(|b| !b.is_ascii_whitespace()) {
            self.pos += 1;
        }
        (self.pos > start).then(|| (&self.bytes[start..self.pos], self.line))
    }

    /// Skips to the start of the next line.
    pub(crate) fn skip_line(&mut self) {
        while let Some(&b) = self.bytes.get(self.pos) {
            self.pos += 1;
            if b == b'\n' {
                self.line += 1;
                return;
            }
        }
    }

    /// The line the stream is on (of the last token, or of the end of the data).
    pub(crate) fn line(&self) -> usize {
        self.line
    }

    pub(crate) fn remaining_bytes(&self) -> usize {
        self.bytes.len() - self.pos
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_track_lines_and_crlf() {
        let mut t = Tokens::new(b"a b\r\n\n  c\t#d", 1);
        assert_eq!(t.next_token(), Some((&b"a"[..], 1)));
        assert_eq!(t.next_token(), Some((&b"b"[..], 1)));
        assert_eq!(t.next_token(), Some((&b"c"[..], 3)));
        assert_eq!(t.next_token(), Some((&b"#d"[..], 3)));
        assert_eq!(t.next_token(), None);
        let l: Vec<_> = lines(b"x\r\ny").collect();
        assert_eq!(l, vec![(1, &b"x"[..]), (2, &b"y"[..])]);
    }

    #[test]
    fn numbers_parse_and_reject_garbage() {
        assert_eq!(parse_f64(b"-1.5e3"), Some(-1500.0));
        assert_eq!(parse_f64(b"1."), Some(1.0));
        assert!(parse_f64(b"nan").unwrap().is_nan());
        assert_eq!(parse_f64(b"1,5"), None);
        assert_eq!(parse_i64(b"-3"), Some(-3));
        assert_eq!(parse_i64(b"3.0"), None);
        assert_eq!(parse_f64(&[0xff]), None);
    }
}
