//! One-line error reports for the binaries.

use std::error::Error;

/// The error and its causes on one line, `outer: inner: ...`, leaving out a
/// cause whose text the line already holds (typed errors here often put
/// their cause in their own message, and `anyhow` context repeats it).
pub fn one_line(e: &(dyn Error + 'static)) -> String {
    let mut out = String::new();
    let mut cur: Option<&(dyn Error + 'static)> = Some(e);
    while let Some(c) = cur {
        let s = c.to_string();
        if !out.contains(&s) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&s);
        }
        cur = c.source();
    }
    out.replace('\n', " ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Inner;
    impl std::fmt::Display for Inner {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "disk full")
        }
    }
    impl Error for Inner {}

    #[derive(Debug)]
    struct Outer(Inner, bool);
    impl std::fmt::Display for Outer {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            if self.1 {
                write!(f, "a.llsc: cannot write: {}", self.0)
            } else {
                write!(f, "a.llsc: cannot write")
            }
        }
    }
    impl Error for Outer {
        fn source(&self) -> Option<&(dyn Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn causes_are_joined_once() {
        assert_eq!(
            one_line(&Outer(Inner, true)),
            "a.llsc: cannot write: disk full"
        );
        assert_eq!(
            one_line(&Outer(Inner, false)),
            "a.llsc: cannot write: disk full"
        );
    }
}
