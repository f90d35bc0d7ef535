//! One Example (one episode) → its videos, following the key choice of [`super::layout`].
//!
//! Kept apart from discovery so that the per-episode rules (padding views, text fallback, reshaping) read in
//! one place. Failures are scoped as narrowly as possible: a bad view rejects that view, a bad episode-level
//! field rejects the episode, and the rest of the shard is still read.

use std::io::Cursor;

use avdc_datasets::{Frame, TextSource, VideoRecord};
use image::{ImageReader, Limits};
use serde_json::json;

use super::example::{Example, Feature};
use super::layout::{VectorKeys, ViewKey};
use super::{PADDING_MAX_LEVEL, READER_NAME, RldsError, ShardContext, task_from_file_path};
use crate::source::{Loaded, Reject, Warning};

/// Largest image side accepted by the padding check's decoder (matches the shard codec's limit).
const MAX_SIDE: u32 = 16_384;

/// What the shard-level summary needs to know about one episode.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct EpisodeNotes {
    /// Every view was flagged `has_<view> = false`, so the flags were ignored and padding was decided by the
    /// pixels (see [`flags_say_no_view`]).
    pub flags_ignored: bool,
}

/// Decodes one record and appends its videos (or rejects) to `out`.
pub(crate) fn load_episode(
    ctx: &ShardContext,
    record: u64,
    data: Vec<u8>,
    out: &mut Loaded,
) -> EpisodeNotes {
    let episode_id = format!("{}#{record}", ctx.rel);
    let example = match Example::decode(&data) {
        Ok(e) => e,
        Err(source) => {
            let e = RldsError::Example {
                path: ctx.path.clone(),
                record,
                source,
            };
            out.rejects.push(Reject {
                path: episode_id,
                reason: e.to_string(),
            });
            return EpisodeNotes::default();
        }
    };
    drop(data);
    let mut notes = EpisodeNotes::default();
    if let Err(e) = convert(ctx, record, &episode_id, example, out, &mut notes) {
        out.rejects.push(Reject {
            path: episode_id,
            reason: e.to_string(),
        });
    }
    notes
}

/// The value of a view's `has_<view>` flag in this episode: `None` when the view has no flag, or the flag is
/// absent from the record or not a one-element int64 list (then nothing is inferred from it).
fn flag_value(example: &Example, view: &ViewKey) -> Option<bool> {
    match example.get(view.has_flag.as_deref()?) {
        Some(Feature::Int64s(v)) if v.len() == 1 => Some(v[0] != 0),
        _ => None,
    }
}

/// Whether the `has_<view>` flags, taken at their word, would leave the episode without any view: every view
/// has a flag and every flag is false. No recorded episode has zero cameras, so such flags carry no
/// information, and this is exactly what the rail `bridge_dataset` 1.0.0 builder writes for every episode: it
/// sets `has_image_k = f"images{k}" in example["observations"]`, a membership test on the *list* of step
/// dicts, which is always false (the real records of `testdata/data/bridge-rlds-sample` all have
/// `has_image_0..3 = 0` while `image_0..2` hold camera frames and `image_3` the zero padding).
fn flags_say_no_view(flags: &[Option<bool>]) -> bool {
    !flags.is_empty() && flags.iter().all(|f| *f == Some(false))
}

fn feature_err(ctx: &ShardContext, record: u64, key: &str, reason: String) -> RldsError {
    RldsError::Feature {
        path: ctx.path.clone(),
        record,
        key: key.to_owned(),
        reason,
    }
}

fn convert(
    ctx: &ShardContext,
    record: u64,
    episode_id: &str,
    mut example: Example,
    out: &mut Loaded,
    notes: &mut EpisodeNotes,
) -> Result<(), RldsError> {
    let layout = &ctx.layout;
    let (videos_before, rejects_before) = (out.videos.len(), out.rejects.len());
    // Frames of each declared view; T is the first present view's frame count, and every view must agree.
    let mut views: Vec<(&ViewKey, Vec<Vec<u8>>)> = Vec::new();
    let mut steps: Option<usize> = None;
    for view in &layout.views {
        // An empty list may arrive without its kind set; it is zero frames either way.
        let feature = match example.features.remove(&view.key) {
            Some(Feature::Empty) => Some(Feature::Bytes(Vec::new())),
            f => f,
        };
        match feature {
            None => out.warnings.push(Warning {
                path: format!("{episode_id}/{}", view.camera),
                message: format!(
                    "feature {} declared in features.json is absent from the record",
                    view.key
                ),
            }),
            Some(Feature::Bytes(frames)) => {
                let t = *steps.get_or_insert(frames.len());
                if frames.len() != t {
                    out.rejects.push(Reject {
                        path: format!("{episode_id}/{}", view.camera),
                        reason: feature_err(
                            ctx,
                            record,
                            &view.key,
                            format!("{} frames, other views have {t}", frames.len()),
                        )
                        .to_string(),
                    });
                    continue;
                }
                views.push((view, frames));
            }
            Some(other) => {
                return Err(feature_err(
                    ctx,
                    record,
                    &view.key,
                    format!("image feature is a {}", other.kind_name()),
                ));
            }
        }
    }
    let Some(t) = steps else {
        return Err(RldsError::Episode {
            path: ctx.path.clone(),
            record,
            reason: "no image feature present".into(),
        });
    };
    if t == 0 {
        return Err(RldsError::Episode {
            path: ctx.path.clone(),
            record,
            reason: "empty episode (0 steps)".into(),
        });
    }

    let (task, text_source) = task_text(ctx, record, episode_id, &example, out)?;
    let states = layout
        .states
        .as_ref()
        .map(|v| vectors(ctx, record, &example, v, t))
        .transpose()?;
    let actions = layout
        .actions
        .as_ref()
        .map(|v| vectors(ctx, record, &example, v, t))
        .transpose()?;
    let file_path = layout
        .file_path
        .as_deref()
        .and_then(|k| first_text(&example, k));
    let rlds_episode_id = layout
        .episode_id
        .as_deref()
        .and_then(|k| match example.get(k) {
            Some(Feature::Int64s(v)) => v.first().map(|&n| json!(n)),
            Some(Feature::Bytes(v)) => v.first().map(|b| json!(String::from_utf8_lossy(b))),
            _ => None,
        });
    let keys = |v: &Option<VectorKeys>| {
        v.as_ref()
            .map(|v| v.parts.iter().map(|(k, _)| k.clone()).collect::<Vec<_>>())
    };

    // Padding: a view flagged `has_<view> = false` is skipped without decoding, unless the flags would leave no
    // view at all (then they are ignored, see `flags_say_no_view`); any view whose every frame decodes to black
    // is padding too.
    let flags: Vec<Option<bool>> = layout
        .views
        .iter()
        .map(|v| flag_value(&example, v))
        .collect();
    let trust_flags = !flags_say_no_view(&flags);
    notes.flags_ignored = !trust_flags;
    for (view, frames) in views {
        let path = format!("{episode_id}/{}", view.camera);
        let flag = layout
            .views
            .iter()
            .position(|v| v.key == view.key)
            .and_then(|i| flags[i]);
        if trust_flags && flag == Some(false) {
            continue;
        }
        match all_black(&frames) {
            Ok(true) => continue,
            Ok(false) => {}
            Err((frame, msg)) => {
                let reason = feature_err(
                    ctx,
                    record,
                    &view.key,
                    format!("frame {frame} does not decode: {msg}"),
                );
                out.rejects.push(Reject {
                    path,
                    reason: reason.to_string(),
                });
                continue;
            }
        }
        out.videos.push(VideoRecord {
            // `<tfrecord>#<record>/<camera>` both identifies the video and says exactly where its frames are
            // (the pipeline names a bad frame `<source_path>#frame<t>`).
            video_id: path.clone(),
            episode_id: episode_id.to_owned(),
            source: READER_NAME.to_owned(),
            source_path: path,
            task: task.clone(),
            text_source,
            camera: view.camera.clone(),
            fps: ctx.fps,
            frames: frames.into_iter().map(Frame::Encoded).collect(),
            actions: actions.clone(),
            states: states.clone(),
            extra: Some(json!({
                "tfrecord": ctx.rel,
                "record": record,
                "image_key": view.key,
                "encoding_format": view.encoding_format,
                "dataset": ctx.dataset,
                "rlds_episode_id": rlds_episode_id,
                "file_path": file_path,
                "state_keys": keys(&layout.states),
                "action_keys": keys(&layout.actions),
                "has_flag": flag,
            })),
        });
    }
    if out.videos.len() == videos_before && out.rejects.len() == rejects_before {
        out.warnings.push(Warning {
            path: episode_id.to_owned(),
            message: "no video: every view of the episode is padding".into(),
        });
    }
    Ok(())
}

fn first_text(example: &Example, key: &str) -> Option<String> {
    match example.get(key) {
        Some(Feature::Bytes(v)) => v
            .first()
            .map(|b| String::from_utf8_lossy(b).trim().to_owned()),
        _ => None,
    }
}

/// The instruction at step 0, else the `file_path` task folder (with a warning).
fn task_text(
    ctx: &ShardContext,
    record: u64,
    episode_id: &str,
    example: &Example,
    out: &mut Loaded,
) -> Result<(String, TextSource), RldsError> {
    let mut why = "features.json declares no instruction".to_owned();
    if let Some((key, _)) = &ctx.layout.instruction {
        match example.get(key) {
            Some(Feature::Bytes(v)) => match v.first().map(|b| std::str::from_utf8(b)) {
                Some(Ok(s)) if !s.trim().is_empty() => {
                    return Ok((s.trim().to_owned(), TextSource::Instruction));
                }
                Some(Err(_)) => why = format!("{key} at step 0 is not UTF-8"),
                _ => why = format!("{key} is empty at step 0"),
            },
            Some(other) => {
                return Err(feature_err(
                    ctx,
                    record,
                    key,
                    format!("text feature is a {}", other.kind_name()),
                ));
            }
            None => why = format!("{key} is absent"),
        }
    }
    let file_path = ctx
        .layout
        .file_path
        .as_deref()
        .and_then(|k| first_text(example, k));
    match file_path.as_deref().and_then(task_from_file_path) {
        Some(task) => {
            out.warnings.push(Warning {
                path: episode_id.to_owned(),
                message: format!("{why}; task {task:?} taken from the file_path folder name"),
            });
            Ok((task, TextSource::FolderName))
        }
        None => Err(RldsError::Episode {
            path: ctx.path.clone(),
            record,
            reason: format!("{why}, and no episode_metadata/file_path names a task folder"),
        }),
    }
}

/// Assembles a per-step vector from its parts: `[T][sum of part sizes]`.
fn vectors(
    ctx: &ShardContext,
    record: u64,
    example: &Example,
    keys: &VectorKeys,
    t: usize,
) -> Result<Vec<Vec<f32>>, RldsError> {
    let mut parts: Vec<(Vec<f32>, usize)> = Vec::with_capacity(keys.parts.len());
    for (key, per_step) in &keys.parts {
        let values: Vec<f32> = match example.get(key) {
            Some(Feature::Floats(v)) => v.clone(),
            Some(Feature::Int64s(v)) => v.iter().map(|&x| x as f32).collect(),
            Some(Feature::Empty) => Vec::new(),
            Some(Feature::Bytes(_)) => {
                return Err(feature_err(
                    ctx,
                    record,
                    key,
                    "numeric feature is a bytes_list".into(),
                ));
            }
            None => {
                return Err(feature_err(
                    ctx,
                    record,
                    key,
                    "declared in features.json but absent".into(),
                ));
            }
        };
        let n = match per_step {
            Some(n) => *n as usize,
            None if values.len().is_multiple_of(t) => values.len() / t,
            None => {
                return Err(feature_err(
                    ctx,
                    record,
                    key,
                    format!("{} values do not split into {t} steps", values.len()),
                ));
            }
        };
        if values.len() != t * n {
            let reason = format!(
                "{} values, expected {t} steps × {n} = {}",
                values.len(),
                t * n
            );
            return Err(feature_err(ctx, record, key, reason));
        }
        parts.push((values, n));
    }
    Ok((0..t)
        .map(|s| {
            parts
                .iter()
                .flat_map(|(v, n)| v[s * n..(s + 1) * n].iter().copied())
                .collect()
        })
        .collect())
}

/// Whether every frame decodes to black (padding); stops at the first non-black pixel.
/// Errors carry the index of the frame that failed to decode.
fn all_black(frames: &[Vec<u8>]) -> Result<bool, (usize, String)> {
    for (i, bytes) in frames.iter().enumerate() {
        let mut reader = ImageReader::new(Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| (i, e.to_string()))?;
        let mut limits = Limits::default();
        limits.max_image_width = Some(MAX_SIDE);
        limits.max_image_height = Some(MAX_SIDE);
        reader.limits(limits);
        let img = reader.decode().map_err(|e| (i, e.to_string()))?;
        // 8-bit images are checked in place; wider ones (16-bit PNG) through an 8-bit copy.
        let lit = if img.color().bytes_per_pixel() == img.color().channel_count() {
            img.as_bytes().iter().any(|&b| b > PADDING_MAX_LEVEL)
        } else {
            img.to_rgb8()
                .as_raw()
                .iter()
                .any(|&b| b > PADDING_MAX_LEVEL)
        };
        if lit {
            return Ok(false);
        }
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_that_leave_no_view_are_ignored() {
        // The real rail shards: four views, every flag false.
        assert!(flags_say_no_view(&[Some(false); 4]));
        // Flags that keep a view are believed.
        assert!(!flags_say_no_view(&[
            Some(true),
            Some(true),
            Some(false),
            Some(false)
        ]));
        // A view without a (usable) flag may be real: nothing is inferred.
        assert!(!flags_say_no_view(&[Some(false), None]));
        assert!(!flags_say_no_view(&[None]));
        assert!(!flags_say_no_view(&[]));
    }
}
