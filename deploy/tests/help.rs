//! Every command's `--help`, as a user reads it, against the text kept in `tests/help/`
//! (`help-<command>-<subcommand>.txt`; `help-top.txt` is `armrl --help`). Taken before issue
//! 32 moved the arguments into the structs they fill: a change to the CLI's words is a
//! deliberate edit of these files, never a side effect of a refactor.

use std::path::Path;
use std::process::Command;

#[test]
fn every_help_text_is_the_kept_one() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/help");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(
        files.len() >= 20,
        "{} help texts in {}",
        files.len(),
        dir.display()
    );
    let mut differ = Vec::new();
    for file in &files {
        let stem = file.file_stem().unwrap().to_str().unwrap();
        let words = stem.strip_prefix("help-").expect("help-<command>.txt");
        let mut args: Vec<&str> = match words {
            "top" => Vec::new(),
            w => w.split('-').collect(),
        };
        args.push("--help");
        let out = Command::new(env!("CARGO_BIN_EXE_armrl"))
            .args(&args)
            .output()
            .unwrap();
        assert!(out.status.success(), "armrl {}: {out:?}", args.join(" "));
        let kept = std::fs::read_to_string(file).unwrap();
        if String::from_utf8_lossy(&out.stdout) != kept {
            differ.push(format!(
                "armrl {} (kept in {})",
                args.join(" "),
                file.display()
            ));
        }
    }
    assert!(
        differ.is_empty(),
        "the help of these commands changed: {differ:#?}\nif the change is meant, write the new text into the file"
    );
}
