//! The writer side of the pipeline: given each unit's result in order, records rejects, refuses duplicate ids,
//! writes videos and records the resume state after every completed shard.

use std::collections::HashMap;

use avdc_datasets::shard::{ShardWriter, VideoMeta};

use super::state::{self, ResumeRecord, ShardDone};
use super::work::UnitResult;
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

/// Everything writing a unit changes: the shard writer, the resume state, the metadata gathered for the stats,
/// the ids seen and the progress display. With one job the calling thread owns it; with more it sits behind a
/// mutex that whichever pool thread finished the next unit in order takes (`work.rs`).
pub(super) struct Sink<'a> {
    pub(super) cfg: &'a IngestConfig,
    pub(super) start_unit: usize,
    pub(super) skip_videos: usize,
    pub(super) writer: &'a mut ShardWriter,
    pub(super) resume: &'a mut ResumeRecord,
    pub(super) metas: &'a mut Vec<VideoMeta>,
    pub(super) seen: &'a mut HashMap<String, usize>,
    pub(super) reporter: &'a mut state::Reporter,
    /// Shards this run completed, and the count to stop at: the `fault-injection` test hook
    /// (`IngestConfig::stop_after_shards`).
    #[cfg(feature = "fault-injection")]
    pub(super) new_shards: usize,
    #[cfg(feature = "fault-injection")]
    pub(super) stop_after: Option<usize>,
    pub(super) frames_total: u64,
}

impl Sink<'_> {
    /// Writes unit `idx`'s result; units must come in order, starting at `start_unit`.
    pub(super) fn write_unit(&mut self, idx: usize, res: UnitResult) -> Result<(), IngestError> {
        let cfg = self.cfg;
        let resume = &mut *self.resume;
        let skip = if idx == self.start_unit {
            self.skip_videos
        } else {
            0
        };
        // A shard that ends before this unit's first video must not count this unit's rejects and warnings:
        // a resume from (idx, 0) records them again.
        let (rejects_before, warnings_before) = (resume.rejects.len(), resume.warnings.len());
        if skip == 0 {
            resume.rejects.extend(res.rejects.iter().cloned());
            resume.warnings.extend(res.warnings.iter().cloned());
        }
        if cfg.strict
            && let Some(r) = res.rejects.first()
        {
            return Err(IngestError::Strict(r.clone()));
        }
        let n_videos = res.videos.len();
        for (v, p) in res.videos.into_iter().enumerate().skip(skip) {
            if let Some(&first) = self.seen.get(&p.record.video_id) {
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
                resume.rejects.push(r);
                continue;
            }
            let before = self.writer.next_global_index();
            let meta = meta_of(&p);
            let done = self
                .writer
                .write(std::slice::from_ref(&p.record), p.codec)?;
            self.seen.insert(meta.video_id.clone(), self.metas.len());
            self.frames_total += meta.num_frames as u64;
            self.metas.push(meta);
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
                    (resume.rejects.len(), resume.warnings.len())
                };
                resume.shards.push(ShardDone {
                    entry,
                    next_unit,
                    next_video,
                    rejects,
                    warnings,
                });
                resume.write(&cfg.out)?;
                #[cfg(feature = "fault-injection")]
                {
                    self.new_shards += 1;
                    if self.stop_after.is_some_and(|n| self.new_shards >= n) {
                        return Err(IngestError::Stopped(self.new_shards));
                    }
                }
            }
        }
        self.reporter.update(
            (idx + 1) as u64,
            self.metas.len() as u64,
            self.frames_total,
            resume.rejects.len(),
        );
        Ok(())
    }
}
