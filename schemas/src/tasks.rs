//! Benchmark task lists, in benchmark order.

/// The ten LIBERO-Spatial tasks in benchmark order (bddl file stems).
pub const LIBERO_SPATIAL: [&str; 10] = [
    "pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_from_table_center_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_in_the_top_drawer_of_the_wooden_cabinet_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_ramekin_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_cookie_box_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_stove_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate",
    "pick_up_the_black_bowl_on_the_wooden_cabinet_and_place_it_on_the_plate",
];

/// Index of a task name in the benchmark `dataset` (e.g. `libero_spatial`), if known.
pub fn task_index(dataset: &str, task_name: &str) -> Option<i32> {
    let list: &[&str] = match dataset {
        "libero_spatial" => &LIBERO_SPATIAL,
        _ => return None,
    };
    list.iter().position(|t| *t == task_name).map(|i| i as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spatial_tasks_are_in_benchmark_order() {
        assert_eq!(task_index("libero_spatial", LIBERO_SPATIAL[0]), Some(0));
        assert_eq!(
            task_index(
                "libero_spatial",
                "pick_up_the_black_bowl_on_the_wooden_cabinet_and_place_it_on_the_plate"
            ),
            Some(9)
        );
        assert_eq!(task_index("libero_object", LIBERO_SPATIAL[0]), None);
    }
}
