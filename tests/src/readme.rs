//! The code blocks of the README and of the `docs/` pages, as the tests that check them read them.
//!
//! The pages are read in one fixed order, [`PAGES`]: README.md first, then the `docs/` pages in the
//! order listed there. A command that uses what an earlier one made (a policy it trained, a file
//! it wrote) must come after it in that order, so the walkthrough can run them one after another.
//! Every `docs/*.md` file must be listed: [`pages`] fails on one that is not, so no page's
//! commands escape the tests.

use std::fmt;
use std::path::{Path, PathBuf};

/// The binaries whose command lines the tests check.
pub const BINARIES: [&str; 4] = ["cemd", "cemd-actor", "cemd-learner", "cemd-reward-server"];

/// The pages the tests read, relative to the repository root, in the order they read them.
pub const PAGES: [&str; 8] = [
    "README.md",
    "docs/quickstart.md",
    // `cemd expert` and `cemd demos record` here make the policy and `demos.npz` that
    // `cemd-reward-server score` (also here, after them) reads.
    "docs/running.md",
    "docs/configuration.md",
    "docs/experiments.md",
    "docs/cluster.md",
    "docs/reliability.md",
    "docs/protocol.md",
];

/// Where a line is: a page of [`PAGES`] and its line number (from 1). Shown as
/// `docs/running.md line 12`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Location {
    pub page: &'static str,
    pub line: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} line {}", self.page, self.line)
    }
}

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The path of `page` (one of [`PAGES`]).
pub fn page_path(page: &str) -> PathBuf {
    root().join(page)
}

/// The `docs/*.md` files that [`PAGES`] does not list (empty when every page is listed).
pub fn unlisted_docs_pages() -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(root().join("docs")) else { return Vec::new() };
    let mut unlisted: Vec<String> = entries
        .map(|e| format!("docs/{}", e.unwrap().file_name().to_string_lossy()))
        .filter(|p| p.ends_with(".md") && !PAGES.contains(&p.as_str()))
        .collect();
    unlisted.sort();
    unlisted
}

/// Every page of [`PAGES`] with its text, in order. Panics where a listed page is missing or a
/// `docs/*.md` page is not listed.
pub fn pages() -> Vec<(&'static str, String)> {
    let unlisted = unlisted_docs_pages();
    assert!(
        unlisted.is_empty(),
        "{unlisted:?}: not in tests/src/readme.rs's PAGES, so the tests would not read their commands; \
         add each where its commands belong in the order"
    );
    PAGES
        .iter()
        .map(|page| {
            let text = std::fs::read_to_string(page_path(page))
                .unwrap_or_else(|e| panic!("{page} (listed in tests/src/readme.rs's PAGES): {e}"));
            (*page, text)
        })
        .collect()
}

/// The text of the first fenced code block, over the pages in order, whose first line is
/// `first_line`.
pub fn readme_block(first_line: &str) -> Option<String> {
    pages().into_iter().find_map(|(_, text)| block_in(&text, first_line))
}

fn block_in(text: &str, first_line: &str) -> Option<String> {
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

/// The command lines of the pages' fenced code blocks that start with one of [`BINARIES`]
/// (`cargo run --release -p cemd --` counts as `cemd`), without comments, `&` or redirections, in
/// the pages' order and each page's from top to bottom.
pub fn readme_commands() -> Vec<(Location, Vec<String>)> {
    pages()
        .into_iter()
        .flat_map(|(page, text)| {
            commands_in(&text).into_iter().map(move |(line, words)| (Location { page, line }, words))
        })
        .collect()
}

/// [`readme_commands`] of one page's text: (line number from 1, words).
fn commands_in(text: &str) -> Vec<(usize, Vec<String>)> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_keep_their_line_and_join_continuations() {
        let text = "intro\n```sh\ncemd up --env hopper   # a comment\ncemd-actor run \\\n  --id 1 &\nzenoh x\n```\ncemd outside\n";
        let found = commands_in(text);
        assert_eq!(
            found,
            [
                (3, vec!["cemd".to_string(), "up".into(), "--env".into(), "hopper".into()]),
                (4, vec!["cemd-actor".to_string(), "run".into(), "--id".into(), "1".into()]),
            ]
        );
        assert_eq!(Location { page: "docs/running.md", line: 12 }.to_string(), "docs/running.md line 12");
    }
}
