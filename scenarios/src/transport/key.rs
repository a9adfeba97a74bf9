//! Keys and key expressions, checked and matched the way Zenoh does it, in one place: the
//! in-process hub matches with [`key_expr_matches`], and both transports refuse the same keys
//! with [`check_key`] before anything reaches the wire.
//!
//! A key is a `/`-separated list of non-empty chunks (`robot/youbot_a/odometry`). A key
//! expression may also have whole-chunk wildcards: `*` matches exactly one chunk, `**` any
//! number of chunks (zero included). As in Zenoh's canonical form, `**/**` and `**/*` are
//! refused (write `**` and `*/**`), and so are the characters Zenoh reserves (`#`, `?`, `$`)
//! and a `*` inside a chunk.

use super::{Result, TransportError};

/// Checks `key` (relative to the run's namespace): a plain key when `wildcards` is false,
/// a key expression when true.
///
/// # Errors
/// [`TransportError::Key`] naming the key and what is wrong with it.
pub(crate) fn check_key(key: &str, wildcards: bool) -> Result<()> {
    let refuse = |reason: &str| {
        Err(TransportError::Key {
            key: key.to_owned(),
            reason: reason.to_owned(),
        })
    };
    if key.is_empty() {
        return refuse("empty");
    }
    let mut previous_was_double = false;
    for chunk in key.split('/') {
        if chunk.is_empty() {
            return refuse("empty chunk (a leading, trailing or doubled `/`)");
        }
        if let Some(c) = chunk.chars().find(|c| matches!(c, '#' | '?' | '$')) {
            return refuse(&format!("reserved character `{c}`"));
        }
        let double = chunk == "**";
        if chunk == "*" || double {
            if !wildcards {
                return refuse("wildcards are not allowed here (a key, not a key expression)");
            }
            if previous_was_double {
                return refuse("not canonical: write `**` for `**/**` and `*/**` for `**/*`");
            }
        } else if chunk.contains('*') {
            return refuse("`*` must be a whole chunk");
        }
        previous_was_double = double;
    }
    Ok(())
}

/// Whether the key expression `expr` matches the plain key `key` (both checked with
/// [`check_key`]): `*` stands for one chunk, `**` for any number of chunks.
pub(crate) fn key_expr_matches(expr: &str, key: &str) -> bool {
    let expr: Vec<&str> = expr.split('/').collect();
    let key: Vec<&str> = key.split('/').collect();
    chunks_match(&expr, &key)
}

fn chunks_match(expr: &[&str], key: &[&str]) -> bool {
    match expr.split_first() {
        None => key.is_empty(),
        Some((&"**", rest)) => (0..=key.len()).any(|skip| chunks_match(rest, &key[skip..])),
        Some((&chunk, rest)) => match key.split_first() {
            Some((&first, key_rest)) => {
                (chunk == "*" || chunk == first) && chunks_match(rest, key_rest)
            }
            None => false,
        },
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn single_and_double_wildcards_match_as_in_zenoh() {
        // (expression, key, matches): Zenoh's key-expression semantics by hand.
        let cases = [
            ("a/b", "a/b", true),
            ("a/b", "a/c", false),
            ("a/*", "a/b", true),
            ("a/*", "a/b/c", false),
            ("a/*", "a", false),
            ("*/b", "a/b", true),
            ("a/**", "a", true),
            ("a/**", "a/b/c/d", true),
            ("a/**", "ab", false),
            ("**", "a/b/c", true),
            ("**/c", "c", true),
            ("**/c", "a/b/c", true),
            ("**/c", "a/b/c/d", false),
            ("a/**/d", "a/d", true),
            ("a/**/d", "a/b/c/d", true),
            ("a/**/d", "a/b/c", false),
            ("a/*/**", "a", false),
            ("a/*/**", "a/b", true),
            ("sensor/*/odometry", "sensor/youbot_a/odometry", true),
            ("sensor/*/odometry", "sensor/youbot_a/vicon", false),
        ];
        for (expr, key, expected) in cases {
            assert_eq!(key_expr_matches(expr, key), expected, "`{expr}` vs `{key}`");
        }
    }

    #[test]
    fn bad_keys_are_refused_with_the_key_named() {
        for (key, wildcards) in [
            ("", true),
            ("/a", true),
            ("a/", true),
            ("a//b", true),
            ("a/*", false),
            ("a/**", false),
            ("a*", true),
            ("a/b*c", true),
            ("a/#", true),
            ("a?b", true),
            ("$*", true),
            ("**/**", true),
            ("a/**/*", true),
        ] {
            match check_key(key, wildcards) {
                Err(TransportError::Key { key: named, .. }) => assert_eq!(named, key),
                other => panic!("`{key}` (wildcards {wildcards}): {other:?}"),
            }
        }
        for (key, wildcards) in [
            ("a", false),
            ("a/b_c/d-e.f", false),
            ("a/*", true),
            ("*/**", true),
            ("**/a/*", true),
        ] {
            assert!(check_key(key, wildcards).is_ok(), "`{key}`");
        }
    }
}
