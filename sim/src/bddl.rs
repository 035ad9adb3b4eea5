//! What a LIBERO task asks for, read from its BDDL problem file: the `(:goal …)`
//! predicates, so the scripted expert knows which object goes where without
//! anything hard-coded to one task.

/// One goal predicate the expert can reach by pick-and-place.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlaceGoal {
    /// The object to move, e.g. `akita_black_bowl_1`.
    pub object: String,
    /// Where it goes, e.g. `plate_1`.
    pub target: String,
}

/// Why a goal could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BddlError {
    /// There is no `(:goal …)` section, or its parentheses do not balance.
    #[error("the BDDL file has no readable (:goal ...) section")]
    NoGoal,
    /// The goal uses a predicate the expert cannot satisfy by pick-and-place.
    #[error("goal predicate `{0}` is not a pick-and-place goal (supported: On, In)")]
    Unsupported(String),
}

#[derive(Debug, Clone, PartialEq)]
enum Sexp {
    Atom(String),
    List(Vec<Sexp>),
}

fn parse_list(tokens: &[String], at: &mut usize) -> Option<Sexp> {
    let mut items = Vec::new();
    while *at < tokens.len() {
        let t = &tokens[*at];
        *at += 1;
        match t.as_str() {
            "(" => items.push(parse_list(tokens, at)?),
            ")" => return Some(Sexp::List(items)),
            _ => items.push(Sexp::Atom(t.clone())),
        }
    }
    None
}

fn tokens(text: &str) -> Vec<String> {
    let spaced = text.replace('(', " ( ").replace(')', " ) ");
    spaced.split_whitespace().map(str::to_string).collect()
}

/// The pick-and-place goals of a BDDL problem, in order: `(On a b)` and `(In a b)`
/// inside `(:goal (And …))` or `(:goal (…))`.
pub fn place_goals(bddl: &str) -> Result<Vec<PlaceGoal>, BddlError> {
    let start = bddl.find("(:goal").ok_or(BddlError::NoGoal)?;
    let toks = tokens(&bddl[start..]);
    let mut at = 1; // past the opening "("
    let Some(Sexp::List(section)) = parse_list(&toks, &mut at) else {
        return Err(BddlError::NoGoal);
    };
    let mut preds = Vec::new();
    for item in section.into_iter().skip(1) {
        collect_predicates(item, &mut preds);
    }
    let mut goals = Vec::new();
    for p in preds {
        let Sexp::List(parts) = p else { continue };
        let atoms: Vec<&str> = parts
            .iter()
            .filter_map(|s| match s {
                Sexp::Atom(a) => Some(a.as_str()),
                Sexp::List(_) => None,
            })
            .collect();
        match atoms.as_slice() {
            [pred, object, target]
                if pred.eq_ignore_ascii_case("on") || pred.eq_ignore_ascii_case("in") =>
            {
                goals.push(PlaceGoal {
                    object: object.to_string(),
                    target: target.to_string(),
                })
            }
            [pred, ..] => return Err(BddlError::Unsupported(pred.to_string())),
            [] => return Err(BddlError::NoGoal),
        }
    }
    if goals.is_empty() {
        return Err(BddlError::NoGoal);
    }
    Ok(goals)
}

fn collect_predicates(s: Sexp, out: &mut Vec<Sexp>) {
    if let Sexp::List(items) = &s {
        if let Some(Sexp::Atom(head)) = items.first() {
            if head.eq_ignore_ascii_case("and") {
                for i in items.iter().skip(1) {
                    collect_predicates(i.clone(), out);
                }
                return;
            }
        }
    }
    out.push(s);
}

#[cfg(test)]
mod tests {
    use super::*;

    const TASK0: &str = "(define (problem LIBERO_Tabletop_Manipulation)\n (:objects akita_black_bowl_1 - akita_black_bowl)\n  (:goal\n    (And (On akita_black_bowl_1 plate_1))\n  )\n)\n";

    #[test]
    fn the_goal_of_a_spatial_task_is_read() {
        let g = place_goals(TASK0).unwrap();
        assert_eq!(
            g,
            vec![PlaceGoal {
                object: "akita_black_bowl_1".into(),
                target: "plate_1".into()
            }]
        );
    }

    #[test]
    fn several_goals_and_in_are_read_in_order() {
        let text = "(:goal (And (In a_1 basket_1_contain_region) (On b_1 c_1)))";
        let g = place_goals(text).unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].target, "basket_1_contain_region");
        assert_eq!(g[1].object, "b_1");
    }

    #[test]
    fn other_predicates_and_broken_files_are_refused() {
        assert_eq!(
            place_goals("(:goal (And (Open wooden_cabinet_1_top_region)))"),
            Err(BddlError::Unsupported("Open".into()))
        );
        assert_eq!(place_goals("(:objects a b)"), Err(BddlError::NoGoal));
        assert_eq!(place_goals("(:goal (And (On a b)"), Err(BddlError::NoGoal));
    }
}
