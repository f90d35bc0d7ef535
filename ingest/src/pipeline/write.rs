//! The writer side of the pipeline: takes unit results in order from the reorder buffer (or, with one job,
//! processes each unit itself), records rejects, refuses duplicate ids, writes videos and records the resume
//! state after every completed shard.

use std::collections::HashMap;

use avdc_datasets::shard::{ShardWriter, VideoMeta};

use super::state::{self, Progress, ShardDone};
use super::work::Work;
use super::{IngestConfig, IngestError, Processed};
use crate::source::Reject;

fn meta_of(p: &Processed) -> VideoMeta {
    let r = &p.record;
    let (width, height) = avdc_datasets::schema::record_frame_size(r).unwrap_or((0, 0));
    VideoMeta {
        video_id: r.video_id.clone(),
        episode_id: r.episode_id.clone(),
        source: r.source.clone(),
        source_path: r.source_path.clone(),
        task: r.task.clone(),
        text_source: r.text_source,
        camera: r.camera.clone(),
        num_frames: r.frames.len() as u32,
        height,
        width,
        fps: r.fps,
        has_actions: r.actions.is_some(),
        has_states: r.states.is_some(),
        extra: r.extra.as_ref().map(|e| e.to_string()),
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn write_in_order(
    cfg: &IngestConfig,
    total: usize,
    start_unit: usize,
    skip_videos: usize,
    work: &Work,
    inline: bool,
    writer: &mut ShardWriter,
    progress: &mut Progress,
    metas: &mut Vec<VideoMeta>,
    seen: &mut HashMap<String, usize>,
    reporter: &mut state::Reporter,
    new_shards: &mut usize,
) -> Result<(), IngestError> {
    let mut frames_total: u64 = metas.iter().map(|m| m.num_frames as u64).sum();
    for idx in start_unit..total {
        let res = if inline {
            work.run(idx)
        } else {
            let reorder = &work.reorder;
            let mut slots = reorder.slots.lock().unwrap_or_else(|p| p.into_inner());
            let res = loop {
                if let Some(r) = slots.remove(&idx) {
                    break r;
                }
                slots = reorder.ready.wait(slots).unwrap_or_else(|p| p.into_inner());
            };
            drop(slots);
            *reorder.taken.lock().unwrap_or_else(|p| p.into_inner()) = idx + 1;
            reorder.room.notify_all();
            res
        };
        let skip = if idx == start_unit { skip_videos } else { 0 };
        // A shard that ends before this unit's first video must not count this unit's rejects and warnings:
        // a resume from (idx, 0) records them again.
        let (rejects_before, warnings_before) = (progress.rejects.len(), progress.warnings.len());
        if skip == 0 {
            progress.rejects.extend(res.rejects.iter().cloned());
            progress.warnings.extend(res.warnings.iter().cloned());
        }
        if cfg.strict
            && let Some(r) = res.rejects.first()
        {
            return Err(IngestError::Strict(r.clone()));
        }
        let n_videos = res.videos.len();
        for (v, p) in res.videos.into_iter().enumerate().skip(skip) {
            if let Some(&first) = seen.get(&p.record.video_id) {
                let r = Reject {
                    path: p.record.source_path.clone(),
                    reason: format!(
                        "duplicate video_id `{}` (already used by video {first})",
                        p.record.video_id
                    ),
                };
                if cfg.strict {
                    return Err(IngestError::Strict(r));
                }
                progress.rejects.push(r);
                continue;
            }
            let before = writer.next_global_index();
            let meta = meta_of(&p);
            let done = writer.write(std::slice::from_ref(&p.record), p.codec)?;
            seen.insert(meta.video_id.clone(), metas.len());
            frames_total += meta.num_frames as u64;
            metas.push(meta);
            for entry in done {
                let end = entry.first_global_index + entry.rows;
                let (next_unit, next_video) = if end == before {
                    (idx, v)
                } else if v + 1 == n_videos {
                    (idx + 1, 0)
                } else {
                    (idx, v + 1)
                };
                let (rejects, warnings) = if (next_unit, next_video) == (idx, 0) {
                    (rejects_before, warnings_before)
                } else {
                    (progress.rejects.len(), progress.warnings.len())
                };
                progress.shards.push(ShardDone {
                    entry,
                    next_unit,
                    next_video,
                    rejects,
                    warnings,
                });
                progress.write(&cfg.out)?;
                *new_shards += 1;
                if cfg.stop_after_shards.is_some_and(|n| *new_shards >= n) {
                    return Err(IngestError::Stopped(*new_shards));
                }
            }
        }
        reporter.update(
            (idx + 1) as u64,
            metas.len() as u64,
            frames_total,
            progress.rejects.len(),
        );
    }
    Ok(())
}
