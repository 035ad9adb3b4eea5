//! The step clock: decoded topics as streams, the step times, and which sample
//! of each topic every step takes.

use super::decode::{Decoded, ImageRef};
use super::messages::{at, Role};
use super::steps::{Camera, PlannedStep};
use crate::error::IngestError;
use crate::mapping::TopicMapping;
use crate::resample::{fixed_clock, median_period, Matching, Stream};

/// The mapped topics as streams, ready to be sampled at step times. Image streams
/// hold each message's place in its topic (its frame, if kept, stays in [`Decoded`]).
pub(super) struct Streams {
    pub(super) images: Stream<u64>,
    pub(super) wrist: Option<Stream<u64>>,
    pub(super) actions: Stream<Vec<f64>>,
    pub(super) joints: Option<Stream<Vec<f64>>>,
    pub(super) gripper: Option<Stream<f64>>,
}

/// The clock period and the rule every topic is sampled by.
pub(super) struct Alignment {
    pub(super) period: u64,
    pub(super) tolerance: u64,
    pub(super) how: Matching,
}

impl Alignment {
    /// Index of the sample of `s` that step time `t` takes, if one is in reach.
    pub(super) fn sample<T>(&self, s: &Stream<T>, t: u64) -> Option<usize> {
        s.at(t, self.tolerance, self.how)
    }
}

/// Moves the decoded topics into streams, checking every action's length.
pub(super) fn streams(
    file: &str,
    action_topic: &str,
    d: &mut Decoded,
) -> Result<Streams, IngestError> {
    let gripper = d.vectors.get(&Role::Gripper).map(|v| {
        Stream::from_unsorted(
            v.iter()
                .map(|(t, x, _)| (*t, x.first().copied().unwrap_or(0.0)))
                .collect(),
        )
    });
    let actions = d.vectors.remove(&Role::Action).unwrap_or_default();
    for (_, a, i) in &actions {
        let ok = a.len() == 7 || (a.len() == 6 && gripper.is_some());
        if !ok {
            let field = if a.len() == 6 { "gripper" } else { "data" };
            return Err(IngestError::invalid(
                file,
                at(action_topic, *i, field),
                format!(
                    "action has {} values, expected 7 (or 6 from a Twist plus --gripper-topic)",
                    a.len()
                ),
            ));
        }
    }
    let places = |refs: &[(u64, ImageRef)]| {
        Stream::from_unsorted(refs.iter().map(|(t, r)| (*t, r.index)).collect())
    };
    Ok(Streams {
        images: places(&d.images),
        wrist: (!d.wrist.is_empty()).then(|| places(&d.wrist)),
        actions: Stream::from_unsorted(actions.into_iter().map(|(t, a, _)| (t, a)).collect()),
        joints: d
            .vectors
            .remove(&Role::Joint)
            .map(|v| Stream::from_unsorted(v.into_iter().map(|(t, x, _)| (t, x)).collect())),
        gripper,
    })
}

/// The step times (the image stamps, or a fixed rate) and how samples are paired
/// with them; the default tolerance depends on the matching rule.
pub(super) fn clock(m: &TopicMapping, s: &Streams) -> (Vec<u64>, Alignment) {
    let period = match m.rate {
        Some(hz) => (1e9 / hz) as u64,
        None => median_period(&s.images.stamps).unwrap_or(50_000_000),
    };
    let how = m.matching.unwrap_or_default();
    let tolerance = m
        .tolerance
        .map(|s| (s * 1e9) as u64)
        .unwrap_or_else(|| how.default_tolerance(period));
    let times = match m.rate {
        Some(_) => {
            let images = &s.images.stamps;
            let start = images[0].max(s.actions.stamps.first().copied().unwrap_or(0));
            fixed_clock(start, *images.last().unwrap_or(&start), period)
        }
        None => s.images.stamps.clone(),
    };
    let al = Alignment {
        period,
        tolerance,
        how,
    };
    (times, al)
}

impl Streams {
    /// What step time `t` takes, or `None` when a mapped topic has no sample in reach.
    fn pick(&self, t: u64, al: &Alignment) -> Option<PlannedStep> {
        let image = al.sample(&self.images, t)?;
        let a = &self.actions.values[al.sample(&self.actions, t)?];
        let wrist = match &self.wrist {
            Some(w) => Some((Camera::Wrist, w.values[al.sample(w, t)?])),
            None => None,
        };
        let joints = match &self.joints {
            Some(j) => Some(j.values[al.sample(j, t)?].clone()),
            None => None,
        };
        let gripper = if a.len() == 6 {
            let g = self.gripper.as_ref()?;
            g.values[al.sample(g, t)?]
        } else {
            a[6]
        };
        let mut action = [0f32; 7];
        for (x, v) in action.iter_mut().zip(&a[..6]) {
            *x = *v as f32;
        }
        action[6] = gripper as f32;
        Some(PlannedStep {
            agent: (Camera::Agent, self.images.values[image]),
            wrist,
            action,
            joints,
        })
    }

    /// The steps at `times`, dropping (and counting) those missing a mapped topic.
    pub(super) fn plan(
        &self,
        times: impl Iterator<Item = u64>,
        al: &Alignment,
    ) -> (Vec<PlannedStep>, u64) {
        let (mut steps, mut dropped) = (Vec::new(), 0);
        for t in times {
            match self.pick(t, al) {
                Some(step) => steps.push(step),
                None => dropped += 1,
            }
        }
        (steps, dropped)
    }
}
