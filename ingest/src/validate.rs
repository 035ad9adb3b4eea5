//! Format-independent checks every episode passes before anything is written.

use crate::error::IngestError;
use crate::source::{Matrix, StepData};
use raid_schemas::schema::ACTION_DIM;

/// Checks the invariants of `steps`; `loc(field)` says where a field lives in the
/// source (e.g. `data/demo_3/actions`) so errors point at it.
pub fn validate_steps(
    steps: &StepData,
    file: &str,
    loc: &dyn Fn(&str) -> String,
) -> Result<(), IngestError> {
    validate_chunk(steps, 0, file, loc)
}

/// [`validate_steps`] for a chunk of an episode whose first step is step `first`
/// (the step numbers in errors count from the episode's start).
pub fn validate_chunk(
    steps: &StepData,
    first: usize,
    file: &str,
    loc: &dyn Fn(&str) -> String,
) -> Result<(), IngestError> {
    let n = steps.len;
    let dim = ACTION_DIM as usize;
    if n == 0 {
        return Err(IngestError::invalid(
            file,
            loc("actions"),
            "empty demo: 0 steps",
        ));
    }
    if steps.actions.len() != n * dim {
        return Err(IngestError::invalid(
            file,
            loc("actions"),
            format!(
                "expected {} values ({n} steps x {dim}), found {}",
                n * dim,
                steps.actions.len()
            ),
        ));
    }
    if let Some(i) = steps.actions.iter().position(|v| !v.is_finite()) {
        return Err(IngestError::invalid(
            file,
            loc("actions"),
            format!(
                "non-finite value {} at step {}, dim {}",
                steps.actions[i],
                first + i / dim,
                i % dim
            ),
        ));
    }
    let frame = steps.frame_bytes();
    if frame == 0 {
        return Err(IngestError::invalid(
            file,
            loc("obs/agentview_rgb"),
            "frames have zero size",
        ));
    }
    for (name, frames) in [
        ("obs/agentview_rgb", Some(&steps.agentview)),
        ("obs/eye_in_hand_rgb", steps.eye_in_hand.as_ref()),
    ] {
        if let Some(f) = frames {
            if f.len() != n * frame {
                return Err(IngestError::invalid(
                    file,
                    loc(name),
                    format!(
                        "expected {n} frames of {frame} bytes, found {} bytes",
                        f.len()
                    ),
                ));
            }
        }
    }
    for (name, m) in [
        ("obs/joint_states", &steps.joint_states),
        ("obs/gripper_states", &steps.gripper_states),
        ("obs/ee_pos", &steps.ee_pos),
        ("obs/ee_ori", &steps.ee_ori),
        ("obs/ee_states", &steps.ee_states),
        ("robot_states", &steps.robot_states),
        ("states", &steps.states),
    ] {
        check_rows(m.as_ref(), n, first, file, &loc(name))?;
    }
    if let Some(i) = steps.rewards.iter().position(|v| !v.is_finite()) {
        return Err(IngestError::invalid(
            file,
            loc("rewards"),
            format!(
                "non-finite value {} at step {}",
                steps.rewards[i],
                first + i
            ),
        ));
    }
    if steps.rewards.len() != n || steps.dones.len() != n {
        return Err(IngestError::invalid(
            file,
            loc("rewards"),
            format!(
                "length mismatch: {n} steps, {} rewards, {} dones",
                steps.rewards.len(),
                steps.dones.len()
            ),
        ));
    }
    Ok(())
}

/// Checks a per-step matrix: `n` rows of one width, every value finite.
fn check_rows(
    m: Option<&Matrix>,
    n: usize,
    first: usize,
    file: &str,
    location: &str,
) -> Result<(), IngestError> {
    let Some(m) = m else { return Ok(()) };
    if m.width == 0 || m.values.len() != n * m.width {
        return Err(IngestError::invalid(
            file,
            location,
            format!(
                "length mismatch: expected {n} rows, found {} values of width {}",
                m.values.len(),
                m.width
            ),
        ));
    }
    match m.values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(IngestError::invalid(
            file,
            location,
            format!(
                "non-finite value {} at step {}, dim {}",
                m.values[i],
                first + i / m.width,
                i % m.width
            ),
        )),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn steps(n: usize) -> StepData {
        StepData {
            len: n,
            actions: vec![0.1; n * 7],
            rewards: vec![0.0; n],
            dones: vec![false; n],
            height: 2,
            width: 2,
            agentview: vec![0; n * 12],
            ..Default::default()
        }
    }

    fn loc(f: &str) -> String {
        format!("data/demo_0/{f}")
    }

    #[test]
    fn good_steps_pass() {
        validate_steps(&steps(3), "f.hdf5", &loc).unwrap();
    }

    #[test]
    fn empty_demo_is_refused() {
        let e = validate_steps(&steps(0), "f.hdf5", &loc)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "f.hdf5: data/demo_0/actions: empty demo: 0 steps");
    }

    #[test]
    fn short_frames_are_refused() {
        let mut s = steps(3);
        s.agentview.pop();
        let e = validate_steps(&s, "f.hdf5", &loc).unwrap_err().to_string();
        assert!(
            e.contains("data/demo_0/obs/agentview_rgb") && e.contains("3 frames of 12 bytes"),
            "{e}"
        );
    }

    proptest! {
        #[test]
        fn any_non_finite_proprio_is_found(n in 1usize..20, at in 0usize..200, which in 0u8..3) {
            let mut s = steps(n);
            let mut values = vec![0.2; n * 9];
            let i = at % (n * 9);
            values[i] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][which as usize];
            s.joint_states = Some(Matrix { width: 9, values });
            let e = validate_steps(&s, "f.hdf5", &loc).unwrap_err().to_string();
            let expected = "f.hdf5: data/demo_0/obs/joint_states: non-finite value";
            prop_assert!(e.starts_with(expected), "{}", e);
            let at = format!("at step {}, dim {}", i / 9, i % 9);
            prop_assert!(e.contains(&at), "{}", e);
        }

        #[test]
        fn any_non_finite_action_is_found(n in 1usize..20, at in 0usize..140, which in 0u8..3) {
            let mut s = steps(n);
            let i = at % (n * 7);
            s.actions[i] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][which as usize];
            let e = validate_steps(&s, "f.hdf5", &loc).unwrap_err().to_string();
            let expected = format!("at step {}, dim {}", i / 7, i % 7);
            prop_assert!(e.contains(&expected), "{}", e);
        }
    }
}
