//! Turning the steps planned from an MCAP log into chunks of [`StepData`] for a
//! sink: frames come from the first pass when it kept them, else from a second
//! pass over the file, decoded as the chunks need them and dropped once used, so a
//! long log of images never sits in memory whole.

use crate::error::IngestError;
use crate::ros_types::Frame;
use crate::source::{Matrix, StepChunk, StepData, StepSink};
use crate::validate::validate_chunk;
use std::collections::HashMap;

/// Steps handed to the sink at a time.
pub const CHUNK_STEPS: usize = 128;

/// Which camera a frame is of.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum Camera {
    /// The third-person camera (`agentview`).
    Agent,
    /// The wrist camera (`eye_in_hand`).
    Wrist,
}

/// A frame's identity in the log: its camera and its place among its topic's messages.
pub type FrameKey = (Camera, u64);

/// What one step takes: its frames, its action (7 values, gripper last) and its
/// joint positions.
#[derive(Debug, Clone)]
pub struct PlannedStep {
    /// The third-person frame.
    pub agent: FrameKey,
    /// The wrist frame, when the mapping has a wrist camera.
    pub wrist: Option<FrameKey>,
    /// The 7-D action (6 end-effector deltas, then the gripper), from the action topic.
    pub action: [f32; 7],
    /// Joint positions, when mapped.
    pub joints: Option<Vec<f64>>,
}

/// The steps of one episode, planned.
#[derive(Debug)]
pub struct PlannedEpisode {
    /// Its key in the source.
    pub demo_key: String,
    /// Its steps, in order.
    pub steps: Vec<PlannedStep>,
}

/// Builds the chunks of the planned episodes as their frames become available
/// ([`Emitter::offer`]), pushing each full chunk to the sink.
pub struct Emitter<'a> {
    file: &'a str,
    plan: Vec<PlannedEpisode>,
    /// Uses left of every frame not yet consumed.
    uses: HashMap<FrameKey, usize>,
    /// Frames decoded and waiting for their steps.
    ready: HashMap<FrameKey, Frame>,
    /// Next step to emit: episode and step index.
    next: (usize, usize),
    chunk: StepData,
}

impl<'a> Emitter<'a> {
    /// An emitter of `plan`, for errors naming `file`.
    pub fn new(file: &'a str, plan: Vec<PlannedEpisode>) -> Self {
        let mut uses: HashMap<FrameKey, usize> = HashMap::new();
        for step in plan.iter().flat_map(|e| &e.steps) {
            *uses.entry(step.agent).or_default() += 1;
            if let Some(w) = step.wrist {
                *uses.entry(w).or_default() += 1;
            }
        }
        Emitter {
            file,
            plan,
            uses,
            ready: HashMap::new(),
            next: (0, 0),
            chunk: StepData::default(),
        }
    }

    /// Whether some step still needs frame `key` and it is not decoded yet.
    pub fn wants(&self, key: FrameKey) -> bool {
        self.uses.contains_key(&key) && !self.ready.contains_key(&key)
    }

    /// Whether every step was pushed.
    pub fn done(&self) -> bool {
        self.next.0 >= self.plan.len()
    }

    /// Takes frame `key` (if wanted) and pushes every step it completes.
    pub fn offer(
        &mut self,
        key: FrameKey,
        frame: Frame,
        sink: &mut dyn StepSink,
    ) -> Result<(), IngestError> {
        if self.wants(key) {
            self.ready.insert(key, frame);
            self.advance(sink)?;
        }
        Ok(())
    }

    /// Pushes the steps whose frames are all ready, in order.
    fn advance(&mut self, sink: &mut dyn StepSink) -> Result<(), IngestError> {
        while let Some(ep) = self.plan.get(self.next.0) {
            let step = &ep.steps[self.next.1];
            let has = |k: &FrameKey| self.ready.contains_key(k);
            if !has(&step.agent) || !step.wrist.as_ref().is_none_or(has) {
                return Ok(());
            }
            let step = step.clone();
            let total = ep.steps.len();
            self.add(&step);
            self.next.1 += 1;
            let episode_ends = self.next.1 == total;
            if episode_ends || self.chunk.len == CHUNK_STEPS {
                self.push(total, sink)?;
            }
            if episode_ends {
                self.next = (self.next.0 + 1, 0);
            }
        }
        Ok(())
    }

    /// Appends one step to the chunk, releasing frames it used last.
    fn add(&mut self, step: &PlannedStep) {
        let c = &mut self.chunk;
        c.actions.extend_from_slice(&step.action);
        let agent = self.ready.get(&step.agent).expect("checked ready");
        (c.height, c.width) = (agent.height, agent.width);
        c.agentview.extend_from_slice(&agent.rgb);
        if let Some(w) = step.wrist {
            let rgb = &self.ready.get(&w).expect("checked ready").rgb;
            c.eye_in_hand
                .get_or_insert_with(Vec::new)
                .extend_from_slice(rgb);
        }
        if let Some(j) = &step.joints {
            let m = c.joint_states.get_or_insert_with(|| Matrix {
                width: j.len(),
                values: Vec::new(),
            });
            m.values.extend_from_slice(j);
        }
        c.len += 1;
        for key in std::iter::once(step.agent).chain(step.wrist) {
            let left = self
                .uses
                .get_mut(&key)
                .expect("every planned frame is counted");
            *left -= 1;
            if *left == 0 {
                self.uses.remove(&key);
                self.ready.remove(&key);
            }
        }
    }

    /// Validates the chunk and hands it to the sink.
    fn push(&mut self, total: usize, sink: &mut dyn StepSink) -> Result<(), IngestError> {
        let mut steps = std::mem::take(&mut self.chunk);
        // The chunk holds the steps just before the next one of this episode.
        let first = self.next.1 - steps.len;
        steps.rewards = vec![0.0; steps.len];
        steps.dones = (first..first + steps.len).map(|i| i + 1 == total).collect();
        let demo_key = &self.plan[self.next.0].demo_key;
        validate_chunk(&steps, first, self.file, &|f| format!("{demo_key} ({f})"))?;
        sink.push(StepChunk {
            demo_key,
            first,
            total,
            steps,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default)]
    struct Chunks(Vec<(String, usize, usize, StepData)>);

    impl StepSink for Chunks {
        fn push(&mut self, c: StepChunk<'_>) -> Result<(), IngestError> {
            self.0
                .push((c.demo_key.to_string(), c.first, c.total, c.steps));
            Ok(())
        }
    }

    fn frame(v: u8) -> Frame {
        Frame {
            height: 1,
            width: 1,
            rgb: vec![v; 3],
        }
    }

    fn step(agent: u64) -> PlannedStep {
        PlannedStep {
            agent: (Camera::Agent, agent),
            wrist: None,
            action: [agent as f32; 7],
            joints: None,
        }
    }

    #[test]
    fn steps_wait_for_their_frames_and_come_out_in_order_and_in_chunks() {
        let n = CHUNK_STEPS + 3;
        // The second episode reuses frame 0 (a fixed-rate clock faster than the camera).
        let plan = vec![
            PlannedEpisode {
                demo_key: "episode_0".into(),
                steps: (0..n as u64).map(step).collect(),
            },
            PlannedEpisode {
                demo_key: "episode_1".into(),
                steps: vec![step(0)],
            },
        ];
        let mut e = Emitter::new("log.mcap", plan);
        let mut sink = Chunks::default();
        // Frames out of order: nothing is pushed until frame 0 comes.
        for i in (0..n as u64).rev() {
            e.offer((Camera::Agent, i), frame(i as u8), &mut sink)
                .unwrap();
        }
        assert!(e.done());
        let shape: Vec<_> = sink
            .0
            .iter()
            .map(|c| (c.0.as_str(), c.1, c.2, c.3.len))
            .collect();
        assert_eq!(
            shape,
            [
                ("episode_0", 0, n, CHUNK_STEPS),
                ("episode_0", CHUNK_STEPS, n, 3),
                ("episode_1", 0, 1, 1)
            ]
        );
        let last = &sink.0[1].3;
        assert_eq!(last.dones, [false, false, true]);
        assert_eq!(
            last.agentview,
            [128, 128, 128, 129, 129, 129, 130, 130, 130]
        );
        assert_eq!(
            sink.0[2].3.agentview,
            [0, 0, 0],
            "frame 0 kept for its second use"
        );
        assert!(
            e.ready.is_empty() && e.uses.is_empty(),
            "every frame released"
        );
    }

    #[test]
    fn an_unwanted_frame_is_not_kept() {
        let plan = vec![PlannedEpisode {
            demo_key: "episode_0".into(),
            steps: vec![step(1)],
        }];
        let mut e = Emitter::new("log.mcap", plan);
        let mut sink = Chunks::default();
        e.offer((Camera::Agent, 0), frame(0), &mut sink).unwrap();
        e.offer((Camera::Wrist, 1), frame(0), &mut sink).unwrap();
        assert!(e.ready.is_empty() && !e.done());
    }
}
