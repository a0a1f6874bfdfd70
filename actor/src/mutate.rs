//! Mutated copies of a valid input, for tests that a loader refuses bad input with an
//! error and never panics (the in-tree companion of the cargo-fuzz targets in `fuzz/`,
//! run by `cargo test` on every build).

/// `n` mutations of `text`, deterministic in `seed`: bytes flipped, deleted, duplicated,
/// cut short, lines swapped or repeated, and tokens that loaders trip on (NaN, huge
/// numbers, tabs, YAML aliases, unclosed tags) spliced in. Invalid UTF-8 is dropped.
pub fn mutations(text: &str, seed: u64, n: usize) -> Vec<String> {
    const TOKENS: [&str; 14] = [
        "NaN",
        "-inf",
        "1e400",
        "-0",
        "\t",
        ": ",
        "- ",
        "*a",
        "&a ",
        "<link",
        "/>",
        "\"",
        "\u{0}",
        "99999999999999999999",
    ];
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let mut b = text.as_bytes().to_vec();
        for _ in 0..1 + next() % 4 {
            if b.is_empty() {
                break;
            }
            let i = (next() % b.len() as u64) as usize;
            match next() % 7 {
                0 => b[i] ^= 1 << (next() % 7),
                1 => {
                    let end = (i + 1 + (next() % 16) as usize).min(b.len());
                    b.drain(i..end);
                }
                2 => {
                    let end = (i + 1 + (next() % 32) as usize).min(b.len());
                    let chunk = b[i..end].to_vec();
                    b.splice(i..i, chunk);
                }
                3 => b.truncate(i),
                4 => {
                    let token = TOKENS[(next() % TOKENS.len() as u64) as usize];
                    b.splice(i..i, token.bytes());
                }
                5 => {
                    // A line repeated (duplicate keys) or moved.
                    let s = String::from_utf8_lossy(&b).into_owned();
                    let mut lines: Vec<&str> = s.lines().collect();
                    if lines.len() > 1 {
                        let (x, y) = (
                            (next() % lines.len() as u64) as usize,
                            (next() % lines.len() as u64) as usize,
                        );
                        if next() % 2 == 0 {
                            lines.swap(x, y);
                        } else {
                            lines.insert(y, lines[x]);
                        }
                    }
                    b = lines.join("\n").into_bytes();
                }
                _ => {
                    // A number replaced by an extreme one.
                    if b[i].is_ascii_digit() {
                        let token = TOKENS[(next() % 3) as usize + 1];
                        b.splice(i..i + 1, token.bytes());
                    }
                }
            }
        }
        if let Ok(s) = String::from_utf8(b) {
            out.push(s);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutations_are_deterministic_and_differ_from_the_input() {
        let text = "a: 1\nb:\n  c: 2.5\n";
        let m = mutations(text, 7, 50);
        assert_eq!(m, mutations(text, 7, 50));
        assert_eq!(m.len(), 50);
        assert!(m.iter().filter(|s| s.as_str() != text).count() > 40);
    }

    /// The robot loader refuses mutated URDFs with an error, never a panic.
    #[test]
    fn mutated_urdfs_are_refused_or_loaded_never_a_panic() {
        let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets");
        for (file, ee) in [("panda.urdf", "panda_tcp"), ("ur5_stick.urdf", "stick")] {
            let text = std::fs::read_to_string(assets.join(file)).unwrap();
            let (mut ok, mut refused) = (0, 0);
            for (k, m) in mutations(&text, 11, 300).iter().enumerate() {
                let r = std::panic::catch_unwind(|| {
                    crate::robot::RobotModel::from_str(m, file, &assets, ee).map(|_| ())
                });
                match r {
                    Ok(Ok(())) => ok += 1,
                    Ok(Err(e)) => {
                        refused += 1;
                        assert!(e.to_string().contains(file), "{e}");
                    }
                    Err(_) => panic!("{file}: mutation {k} made the loader panic:\n{m}"),
                }
            }
            assert!(
                ok > 0 && refused > 0,
                "{file}: {ok} loaded, {refused} refused"
            );
        }
    }
}
