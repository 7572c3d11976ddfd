//! The README's code blocks, as the tests that check them read them.

use std::path::{Path, PathBuf};

/// The binaries whose README command lines the tests check.
pub const BINARIES: [&str; 4] = ["cemd", "cemd-actor", "cemd-learner", "cemd-reward-server"];

pub fn readme_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md")
}

/// The text of the README's first fenced code block whose first line is `first_line`.
pub fn readme_block(first_line: &str) -> Option<String> {
    let text = std::fs::read_to_string(readme_path()).ok()?;
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        if line.trim_start().starts_with("```") {
            let block: Vec<&str> =
                lines.by_ref().take_while(|l| !l.trim_start().starts_with("```")).collect();
            if block.first().is_some_and(|l| l.trim() == first_line) {
                return Some(block.join("\n") + "\n");
            }
        }
    }
    None
}

/// The command lines of the README's fenced code blocks that start with one of [`BINARIES`]
/// (`cargo run --release -p cemd --` counts as `cemd`), without comments, `&` or redirections.
pub fn readme_commands() -> Vec<(usize, Vec<String>)> {
    let path = readme_path();
    let text = std::fs::read_to_string(&path).unwrap();
    let mut commands = Vec::new();
    let mut in_block = false;
    // A line ending in `\` continues on the next: (first line number, the text so far).
    let mut pending: Option<(usize, String)> = None;
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            in_block = !in_block;
            continue;
        }
        if !in_block {
            continue;
        }
        let (n, joined) = match pending.take() {
            Some((first, before)) => (first, format!("{before} {}", line.trim())),
            None => (n, line.trim().to_string()),
        };
        if let Some(head) = joined.strip_suffix('\\') {
            pending = Some((n, head.trim_end().to_string()));
            continue;
        }
        let line = joined.replacen("cargo run --release -p cemd --", "cemd", 1);
        // A comment starts at a `#` after whitespace; a redirection or `&` ends the command.
        let line = line.split(" #").next().unwrap();
        let line = line.split(" >").next().unwrap().trim().trim_end_matches('&').trim();
        let words = shell_words(line);
        if words.first().is_some_and(|w| BINARIES.contains(&w.as_str())) {
            commands.push((n + 1, words));
        }
    }
    commands
}

/// Whitespace-separated words, with '...' and "..." quoting.
pub fn shell_words(line: &str) -> Vec<String> {
    let (mut words, mut word, mut quote, mut any) = (Vec::new(), String::new(), None, false);
    for c in line.chars() {
        match (quote, c) {
            (None, '\'' | '"') => (quote, any) = (Some(c), true),
            (Some(q), c) if c == q => quote = None,
            (None, c) if c.is_whitespace() => {
                if any {
                    words.push(std::mem::take(&mut word));
                    any = false;
                }
            }
            (_, c) => {
                word.push(c);
                any = true;
            }
        }
    }
    if any {
        words.push(word);
    }
    words
}
