//! One concern per room (issue 19): no Rust source file of the workspace holds more than 800
//! lines of code before its unit tests (blank and comment-only lines not counted), and
//! `src/main.rs` only parses and dispatches (at most 150). A file that grows past this holds two
//! things: split it by concern rather than raising the bar.

use std::path::{Path, PathBuf};

const MOST_CODE_LINES: usize = 800;
const MOST_MAIN_LINES: usize = 150;

/// Lines of code before the first `#[cfg(test)]` at the start of a line.
fn code_lines(text: &str) -> usize {
    text.lines()
        .take_while(|l| !l.starts_with("#[cfg(test)]"))
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("//"))
        .count()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn no_source_file_holds_more_than_800_lines_of_code_before_its_tests() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for dir in [
        "src",
        "tests",
        "firmware-sim/src",
        "firmware-sim/tests",
        "firmware-sim/benches",
        "firmware-sim/examples",
        "testkit/src",
    ] {
        rust_files(&root.join(dir), &mut files);
    }
    assert!(files.len() > 100, "found only {} files", files.len());
    let mut over: Vec<(usize, String)> = files
        .iter()
        .map(|f| {
            let n = code_lines(&std::fs::read_to_string(f).unwrap());
            (n, f.strip_prefix(root).unwrap().display().to_string())
        })
        .filter(|(n, _)| *n > MOST_CODE_LINES)
        .collect();
    over.sort();
    assert!(
        over.is_empty(),
        "files over {MOST_CODE_LINES} lines of code: {over:?}"
    );
    let main = code_lines(&std::fs::read_to_string(root.join("src/main.rs")).unwrap());
    assert!(
        main <= MOST_MAIN_LINES,
        "src/main.rs has {main} lines of code"
    );
}

#[test]
fn the_count_skips_comments_blanks_and_the_tests() {
    let text = "//! doc\n\nfn a() {}\n    // why\nfn b() {}\n#[cfg(test)]\nmod tests {}\n";
    assert_eq!(code_lines(text), 2);
}
