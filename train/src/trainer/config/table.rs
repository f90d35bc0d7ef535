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

/// Parses one `--set` value: a TOML literal (`100`, `1e-4`, `true`, `[1, 2]`, `"text"`), or, when it does not
/// parse as one, the raw text as a string (`--set data.path=out/mw`).
pub fn parse_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// Applies `key.path=value` overrides to a TOML table, creating tables on the way.
pub fn apply_overrides(table: &mut toml::Table, sets: &[String]) -> Result<(), ConfigError> {
    for arg in sets {
        let (key, raw) = arg
            .split_once('=')
            .ok_or_else(|| ConfigError::BadOverride {
                arg: arg.clone(),
                message: "expected key=value".into(),
            })?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(ConfigError::BadOverride {
                arg: arg.clone(),
                message: "empty key".into(),
            });
        }
        let parts: Vec<&str> = key.split('.').collect();
        let mut cur = &mut *table;
        for (i, p) in parts[..parts.len() - 1].iter().enumerate() {
            let entry = cur
                .entry((*p).to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            cur = match entry {
                toml::Value::Table(t) => t,
                _ => {
                    return Err(ConfigError::BadOverride {
                        arg: arg.clone(),
                        message: format!("{} is not a table", parts[..=i].join(".")),
                    });
                }
            };
        }
        cur.insert(parts[parts.len() - 1].to_string(), parse_value(raw.trim()));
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
            &[
                "train.steps=25".into(),
                "path=out/mw".into(),
                "train.lr=0.5".into(),
            ],
        )
        .unwrap();
        let c: Cfg = from_table(t.clone(), "x").unwrap();
        assert_eq!(c.train.steps, 25);
        assert_eq!(c.path, "out/mw");
        assert_eq!(c.train.lr, 0.5);
        apply_overrides(&mut t, &["train.stepz=3".into()]).unwrap();
        let e = from_table::<Cfg>(t, "x.toml").unwrap_err().to_string();
        assert!(e.contains("stepz"), "{e}");
        let mut t2: toml::Table = "path = 'a'".parse().unwrap();
        let e = apply_overrides(&mut t2, &["path.x=1".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("path is not a table"), "{e}");
        assert!(apply_overrides(&mut t2, &["novalue".into()]).is_err());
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
