//! The commands of the README and of the `docs/` pages are what the binaries accept: every `cemd`,
//! `cemd-actor`, `cemd-learner` and `cemd-reward-server` line of their code blocks is parsed by the
//! command line it names (the `cemd` launcher's own clap parser; the component binaries' `run` with
//! `--print-config` appended, which resolves every flag and setting and starts nothing; their
//! offline commands run, on the pages' placeholder files, far enough to be past clap).
//! `readme_walkthrough.rs` then runs them and checks what they make. The pages and their order:
//! `cemd_tests::readme::PAGES`.

use std::process::Command;

use clap::Parser;

use cemd_tests::binary;
use cemd_tests::readme::{page_path, readme_commands, shell_words, unlisted_docs_pages, BINARIES, PAGES};

#[test]
fn shell_words_split_like_a_shell() {
    assert_eq!(
        shell_words(r#"cemd up --set 'a=b c' --x "" y"#),
        ["cemd", "up", "--set", "a=b c", "--x", "", "y"]
    );
}

#[test]
fn every_docs_page_is_read_in_the_fixed_order() {
    assert_eq!(PAGES[0], "README.md", "the README is read first");
    for page in PAGES {
        assert!(page_path(page).is_file(), "{page} is listed in tests/src/readme.rs's PAGES but missing");
    }
    let unlisted = unlisted_docs_pages();
    assert!(unlisted.is_empty(), "{unlisted:?}: in docs/ but not in tests/src/readme.rs's PAGES");
}

#[test]
fn every_readme_command_is_accepted_by_the_binary_it_names() {
    let commands = readme_commands();
    // The pages hold this many at least: a parser that found none would pass.
    assert!(commands.len() >= 20, "only {} commands found in {PAGES:?}", commands.len());
    let mut checked = std::collections::BTreeMap::<&str, usize>::new();
    for (at, words) in &commands {
        let bin = BINARIES.iter().find(|b| **b == words[0]).unwrap();
        *checked.entry(bin).or_default() += 1;
        if *bin == "cemd" {
            if let Err(e) = cemd::cli::Cli::try_parse_from(words) {
                panic!("{at}: `{}` is refused:\n{e}", words.join(" "));
            }
            // A run's settings (`--set` keys included) resolve, unless they come from a file
            // the pages only name.
            let runs = ["up", "expert", "node"].contains(&words[1].as_str());
            if runs && !words.iter().any(|w| w == "--config") {
                let mut resolve = Command::new(binary(bin));
                resolve.args(&words[1..]);
                if !words.iter().any(|w| w == "--print-config") {
                    resolve.arg("--print-config");
                }
                let out = resolve.output().unwrap();
                assert!(
                    out.status.success(),
                    "{at}: `{}` does not resolve:\n{}",
                    words.join(" "),
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            continue;
        }
        if words[1] != "run" {
            // An offline command (`score`): clap refuses what it does not accept with status 2;
            // anything else (here: the pages' placeholder files are missing) is past parsing.
            let out = Command::new(binary(bin)).args(&words[1..]).output().unwrap();
            assert_ne!(
                out.status.code(),
                Some(2),
                "{at}: `{}` is refused:\n{}",
                words.join(" "),
                String::from_utf8_lossy(&out.stderr)
            );
            continue;
        }
        // The component binaries: resolve the settings and stop.
        let out = Command::new(binary(bin)).args(&words[1..]).arg("--print-config").output().unwrap();
        assert!(
            out.status.success(),
            "{at}: `{}` fails:\n{}",
            words.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
        let printed: toml::Table = toml::from_str(&String::from_utf8_lossy(&out.stdout)).unwrap();
        // Each given `--env X` reached the config it prints.
        if let Some(env) = words.iter().position(|w| w == "--env").map(|i| &words[i + 1]) {
            assert!(printed.to_string().contains(&format!("\"{env}\"")), "{at}: {printed}");
        }
    }
    for bin in BINARIES {
        assert!(checked.contains_key(bin), "{PAGES:?} show no `{bin}` command: {checked:?}");
    }
}
