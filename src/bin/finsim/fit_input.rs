//! Which of finlog's files `finsim fit` reads: a file as given, or, given finlog's directory,
//! the files of the link's last experiment there. finlog starts a file of its own for each
//! experiment, `STEM-NNN-ident-l<link>-g<generation>.mcap` (a long one rotated by size goes on
//! in the next number with the same label), so the names say where each experiment is.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// One experiment's files, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    /// The run's stem and the experiment's label, the files' common name.
    pub key: (String, String),
    /// Its files, in number order.
    pub files: Vec<PathBuf>,
}

/// The experiments of link `link` (1-4) among finlog's files in `dir`, oldest first.
pub fn experiments_in(dir: &Path, link: usize) -> Result<Vec<Experiment>> {
    let label = format!("-ident-l{link}-g");
    let mut named: Vec<((String, String), String, PathBuf)> = vec![];
    for e in std::fs::read_dir(dir).with_context(|| dir.display().to_string())? {
        let path = e.with_context(|| dir.display().to_string())?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some(base) = name.strip_suffix(".mcap") else {
            continue;
        };
        let Some(i) = base.find(&label) else { continue };
        let Some((stem, number)) = base[..i].rsplit_once('-') else {
            continue;
        };
        if path.is_file() {
            let key = (stem.to_string(), base[i..].to_string());
            named.push((key, number.to_string(), path));
        }
    }
    named.sort();
    let mut out: Vec<Experiment> = vec![];
    for (key, _, path) in named {
        match out.last_mut() {
            Some(x) if x.key == key => x.files.push(path),
            _ => out.push(Experiment {
                key,
                files: vec![path],
            }),
        }
    }
    // oldest first: by the run, then by its first file's number
    Ok(out)
}

/// The files to fit for `log` (a file, or finlog's directory) and link `link` (1-4), with a
/// note for the user when a directory held more than one experiment of the link.
pub fn choose(log: &Path, link: usize) -> Result<(Vec<PathBuf>, Option<String>)> {
    if !log.is_dir() {
        return Ok((vec![log.to_path_buf()], None));
    }
    let mut found = experiments_in(log, link)?;
    let Some(last) = found.pop() else {
        bail!(
            "{}: no experiment of link {link} among finlog's files (*-ident-l{link}-g*.mcap); \
             run one with finctl ident --link {link}",
            log.display()
        );
    };
    let note = (!found.is_empty()).then(|| {
        let others: Vec<String> = found
            .iter()
            .map(|x| x.files[0].display().to_string())
            .collect();
        format!(
            "{} holds {} experiments of link {link}; fitting the last ({}); name a file to fit \
             another: {}",
            log.display(),
            found.len() + 1,
            last.files[0].display(),
            others.join(", ")
        )
    });
    Ok((last.files, note))
}

/// Why `file` has no experiment of link `link`, and where its directory has one.
pub fn no_experiment(file: &Path, link: usize) -> String {
    let dir = file
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let there = experiments_in(dir, link).unwrap_or_default();
    let hint = match there.last() {
        Some(x) => format!(
            "; the last experiment of link {link} beside it is in {} (or give the directory: \
             finsim fit {} --link {link})",
            x.files[0].display(),
            dir.display()
        ),
        None => format!(
            "; none of the finlog files beside it holds one either (run one with finctl ident \
             --link {link}), or give --from and --to to fit a window of other data"
        ),
    };
    format!(
        "{}: no experiment of link {link} in it (nothing to fit: the link ran another mode){hint}",
        file.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_experiments_files_are_grouped_and_the_last_is_chosen() {
        let dir = std::env::temp_dir().join(format!("fit-input-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for name in [
            "run-000.mcap",
            "run-001-ident-l3-g2.mcap",
            "run-002-ident-l3-g2.mcap",
            "run-003.mcap",
            "run-004-ident-l1-g3.mcap",
            "run-005-ident-l3-g4.mcap",
            "notes-ident-l3-g9.txt",
        ] {
            std::fs::write(dir.join(name), b"").unwrap();
        }
        let x = experiments_in(&dir, 3).unwrap();
        assert_eq!(x.len(), 2);
        assert_eq!(
            x[0].files,
            [
                dir.join("run-001-ident-l3-g2.mcap"),
                dir.join("run-002-ident-l3-g2.mcap")
            ]
        );
        let (files, note) = choose(&dir, 3).unwrap();
        assert_eq!(files, [dir.join("run-005-ident-l3-g4.mcap")]);
        assert!(note.unwrap().contains("run-001-ident-l3-g2.mcap"));
        let (files, note) = choose(&dir, 1).unwrap();
        assert_eq!((files.len(), note), (1, None));
        let e = choose(&dir, 2).unwrap_err().to_string();
        assert!(e.contains("no experiment of link 2"), "{e}");
        let why = no_experiment(&dir.join("run-003.mcap"), 3);
        assert!(why.contains("run-005-ident-l3-g4.mcap"), "{why}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
