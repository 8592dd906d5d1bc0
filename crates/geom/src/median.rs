//! The median of a sample, as the planner's checks and the colour band read it.

use std::cmp::Ordering;

/// The upper median of `v` (the middle value, the upper of the two middle ones for an
/// even count) in the order `cmp`, found in place; `None` for an empty sample.
pub fn upper_median<T: Copy>(v: &mut [T], cmp: impl FnMut(&T, &T) -> Ordering) -> Option<T> {
    if v.is_empty() {
        return None;
    }
    let k = v.len() / 2;
    Some(*v.select_nth_unstable_by(k, cmp).1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_upper_middle_of_a_sorted_copy() {
        assert_eq!(upper_median(&mut [3u8, 1, 2], u8::cmp), Some(2));
        assert_eq!(upper_median(&mut [4.0, 1.0, 3.0, 2.0], f64::total_cmp), Some(3.0));
        assert_eq!(upper_median::<u8>(&mut [], u8::cmp), None);
    }
}
