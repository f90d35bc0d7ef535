//! The TOML side of the run config: parse a file into a table, apply `--set key=value` overrides, deserialise,
//! and hash or diff resolved values.
//!
//! Why tables: overrides are dotted paths into the file as the user wrote it, and version upgrades
//! ([`super::upgrade`]) rewrite an old file's keys before it is deserialised, so both work on the table, and only the
//! result is typed. A mistyped key in the file or in `--set` is an error that names it, never silently ignored.

use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};

/// Errors loading a config.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The TOML does not parse or does not fit the config struct (the message names the key).
    #[error("config {what}: {message}")]
    Invalid {
        /// The file, or `--set` for overrides.
        what: String,
        /// Parser message (names the key).
        message: String,
    },
    /// An override is not of the form `key=value`, or its key path crosses a non-table value.
    #[error("--set {arg:?}: {message}")]
    BadOverride {
        /// The argument as given.
        arg: String,
        /// What is wrong.
        message: String,
    },
}

/// One `--set key.path=value` of the command line, parsed when the command line is: the key's path and the
/// value, a TOML literal (`100`, `1e-4`, `true`, `[1, 2]`, `"text"`) or, when the text does not parse as one,
/// the raw text as a string (`--set data.path=out/mw`). Code that changes a config changes its typed fields;
/// overrides only carry what the user typed to where the config is resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    path: Vec<String>,
    value: toml::Value,
    text: String,
}

impl std::str::FromStr for Override {
    type Err = String;

    fn from_str(arg: &str) -> Result<Override, String> {
        let (key, raw) = arg
            .split_once('=')
            .ok_or_else(|| format!("{arg:?}: expected KEY=VALUE (e.g. train.steps=1000)"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(format!("{arg:?}: an empty key"));
        }
        let raw = raw.trim();
        let value = match format!("v = {raw}").parse::<toml::Table>() {
            Ok(mut t) => t
                .remove("v")
                .unwrap_or_else(|| toml::Value::String(raw.to_string())),
            Err(_) => toml::Value::String(raw.to_string()),
        };
        Ok(Override {
            path: key.split('.').map(String::from).collect(),
            value,
            text: arg.to_string(),
        })
    }
}

impl std::fmt::Display for Override {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl Override {
    /// The dotted key.
    pub fn key(&self) -> String {
        self.path.join(".")
    }
}

/// Parses `KEY=VALUE` texts (tests, and tools that take overrides from somewhere other than clap).
pub fn overrides(texts: &[&str]) -> Result<Vec<Override>, ConfigError> {
    texts
        .iter()
        .map(|t| {
            t.parse().map_err(|message| ConfigError::BadOverride {
                arg: t.to_string(),
                message,
            })
        })
        .collect()
}

/// Applies overrides to a TOML table, creating tables on the way.
pub fn apply_overrides(table: &mut toml::Table, sets: &[Override]) -> Result<(), ConfigError> {
    for o in sets {
        let (last, parents) = o.path.split_last().expect("an override has a key");
        let mut cur = &mut *table;
        for (i, p) in parents.iter().enumerate() {
            let entry = cur
                .entry(p.clone())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            cur = match entry {
                toml::Value::Table(t) => t,
                _ => {
                    return Err(ConfigError::BadOverride {
                        arg: o.text.clone(),
                        message: format!("{} is not a table", o.path[..=i].join(".")),
                    });
                }
            };
        }
        cur.insert(last.clone(), o.value.clone());
    }
    Ok(())
}

/// Deserialises a config struct from a TOML table (errors name the key).
pub fn from_table<T: DeserializeOwned>(table: toml::Table, what: &str) -> Result<T, ConfigError> {
    T::deserialize(toml::Value::Table(table)).map_err(|e| ConfigError::Invalid {
        what: what.to_string(),
        message: e.to_string(),
    })
}

/// Reads a TOML file into a table.
pub fn read_table(path: &Path) -> Result<toml::Table, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_table(&text, &path.display().to_string())
}

/// Parses TOML text into a table; `what` names it in errors.
pub fn parse_table(text: &str, what: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>()
        .map_err(|e| ConfigError::Invalid {
            what: what.to_string(),
            message: e.to_string(),
        })
}

/// A resolved config as a table (to apply overrides to it).
pub fn to_table<T: Serialize>(config: &T) -> Result<toml::Table, ConfigError> {
    match toml::Value::try_from(config) {
        Ok(toml::Value::Table(t)) => Ok(t),
        Ok(other) => Err(ConfigError::Invalid {
            what: "resolved config".into(),
            message: format!("is a {}, not a table", other.type_str()),
        }),
        Err(e) => Err(ConfigError::Invalid {
            what: "resolved config".into(),
            message: e.to_string(),
        }),
    }
}

/// The resolved config as TOML text (what is saved in the run folder).
pub fn to_toml<T: Serialize>(config: &T) -> Result<String, ConfigError> {
    toml::to_string_pretty(config).map_err(|e| ConfigError::Invalid {
        what: "resolved config".into(),
        message: e.to_string(),
    })
}

/// sha256 of the config's canonical JSON (sorted keys): identifies the resolved config in checkpoints.
pub fn hash<T: Serialize>(config: &T) -> String {
    let v = serde_json::to_value(config).unwrap_or(serde_json::Value::Null);
    hex::encode(Sha256::digest(v.to_string().as_bytes()))
}

/// Keys (dotted paths) whose values differ between two configs, in sorted order: used to refuse changes to
/// shape-defining settings on resume, naming the key.
pub fn changed_keys<T: Serialize>(a: &T, b: &T) -> Vec<String> {
    fn walk(prefix: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    let null = serde_json::Value::Null;
                    walk(
                        &p,
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        out,
                    );
                }
            }
            _ if a != b => out.push(prefix.to_string()),
            _ => {}
        }
    }
    let mut out = Vec::new();
    let va = serde_json::to_value(a).unwrap_or(serde_json::Value::Null);
    let vb = serde_json::to_value(b).unwrap_or(serde_json::Value::Null);
    walk("", &va, &vb, &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, Serialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Train {
        steps: u64,
        lr: f64,
    }
    #[derive(Debug, Deserialize, Serialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        train: Train,
        path: String,
    }

    #[test]
    fn overrides_apply_and_unknown_keys_are_named() {
        let mut t: toml::Table = "path = 'a'\n[train]\nsteps = 10\nlr = 1e-4\n"
            .parse()
            .unwrap();
        apply_overrides(
            &mut t,
            &overrides(&["train.steps=25", "path=out/mw", "train.lr=0.5"]).unwrap(),
        )
        .unwrap();
        let c: Cfg = from_table(t.clone(), "x").unwrap();
        assert_eq!(c.train.steps, 25);
        assert_eq!(c.path, "out/mw");
        assert_eq!(c.train.lr, 0.5);
        apply_overrides(&mut t, &overrides(&["train.stepz=3"]).unwrap()).unwrap();
        let e = from_table::<Cfg>(t, "x.toml").unwrap_err().to_string();
        assert!(e.contains("stepz"), "{e}");
        let mut t2: toml::Table = "path = 'a'".parse().unwrap();
        let e = apply_overrides(&mut t2, &overrides(&["path.x=1"]).unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("path is not a table"), "{e}");
        assert!(overrides(&["novalue"]).is_err());
        assert!(overrides(&["a..b=1"]).is_err());
    }

    #[test]
    fn changed_keys_names_the_differences() {
        let a = Cfg {
            train: Train { steps: 1, lr: 1.0 },
            path: "p".into(),
        };
        let b = Cfg {
            train: Train { steps: 2, lr: 1.0 },
            path: "q".into(),
        };
        assert_eq!(changed_keys(&a, &b), vec!["path", "train.steps"]);
        assert!(changed_keys(&a, &a).is_empty());
        assert_ne!(hash(&a), hash(&b));
    }
}
