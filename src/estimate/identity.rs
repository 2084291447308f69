//! Stable source numbers: each estimate's candidates take the numbers of the previous
//! estimate's candidates they continue, so `#2` on the screen, in the summary, the report
//! and the log is one source for the whole run.

use super::labeling::{Candidate, Status};

/// Give `new` candidates ids: the id of the nearest previous candidate within `radius_m`
/// (closest pairs first, each previous id used once; a resolved one before the others),
/// else the next unused id from `next_id`. Ids start at 1.
pub fn carry_ids(
    new: &mut [Candidate],
    previous: &[Candidate],
    radius_m: f64,
    next_id: &mut usize,
) {
    let mut pairs: Vec<(bool, f64, usize, usize)> = Vec::new();
    // Squared distances rule out the far pairs first: libm's `hypot` for each of a paper
    // estimate's hundred-by-hundred pairs was 2 % of a Table I run. The bound is a
    // millionth wider than the radius, far beyond rounding, so `hypot` still decides.
    let reach_sq = (radius_m * (1.0 + 1e-6)).powi(2);
    for (i, c) in new.iter().enumerate() {
        for (j, p) in previous.iter().enumerate() {
            let (dx, dy) = (c.source.x() - p.source.x(), c.source.y() - p.source.y());
            if dx * dx + dy * dy > reach_sq {
                continue;
            }
            let d = c.source.distance(&p.source);
            if d <= radius_m {
                // Resolved sources claim their ids first: the operator tracks those.
                pairs.push((p.status != Status::Resolved, d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut taken_new = vec![false; new.len()];
    let mut taken_old = vec![false; previous.len()];
    let mut ids = vec![None; new.len()];
    for (_, _, i, j) in pairs {
        if !taken_new[i] && !taken_old[j] {
            taken_new[i] = true;
            taken_old[j] = true;
            ids[i] = Some(previous[j].id);
        }
    }
    *next_id = (*next_id).max(1);
    for (c, id) in new.iter_mut().zip(ids) {
        c.id = id.unwrap_or_else(|| {
            let id = *next_id;
            *next_id += 1;
            id
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Source;

    fn cand(x: f64, y: f64, status: Status) -> Candidate {
        Candidate {
            id: 0,
            source: Source::ground(x, y, 10.0),
            support: 10,
            confidence: 0.5,
            status,
            at_boundary: false,
        }
    }

    #[test]
    fn a_source_that_moves_a_little_keeps_its_number_and_a_new_one_gets_the_next() {
        let mut next = 1;
        let mut first = vec![
            cand(1.0, 1.0, Status::Resolved),
            cand(5.0, 5.0, Status::Candidate),
        ];
        carry_ids(&mut first, &[], 1.0, &mut next);
        assert_eq!((first[0].id, first[1].id), (1, 2));
        // Reordered, moved by 0.2 m, and a third appears.
        let mut second = vec![
            cand(9.0, 9.0, Status::Candidate),
            cand(5.2, 5.0, Status::Resolved),
            cand(1.1, 0.9, Status::Resolved),
        ];
        carry_ids(&mut second, &first, 1.0, &mut next);
        assert_eq!(
            second.iter().map(|c| c.id).collect::<Vec<_>>(),
            vec![3, 2, 1]
        );
    }

    #[test]
    fn two_new_candidates_near_one_old_one_do_not_share_its_number() {
        let mut next = 1;
        let mut first = vec![cand(1.0, 1.0, Status::Resolved)];
        carry_ids(&mut first, &[], 1.0, &mut next);
        let mut second = vec![
            cand(1.5, 1.0, Status::Candidate),
            cand(1.1, 1.0, Status::Resolved),
        ];
        carry_ids(&mut second, &first, 1.0, &mut next);
        assert_eq!((second[0].id, second[1].id), (2, 1));
    }

    #[test]
    fn a_number_carries_up_to_the_radius_and_not_past_it() {
        // Moved diagonally (both coordinates count) to just inside and just outside 2 m.
        let step = |d: f64| d / 2f64.sqrt();
        for (moved, keeps) in [(1.999, true), (2.001, false), (1.2, true)] {
            let mut next = 1;
            let mut first = vec![cand(3.0, 3.0, Status::Candidate)];
            carry_ids(&mut first, &[], 2.0, &mut next);
            let (x, y) = (3.0 + step(moved), 3.0 - step(moved));
            let mut second = vec![cand(x, y, Status::Candidate)];
            carry_ids(&mut second, &first, 2.0, &mut next);
            assert_eq!(second[0].id == 1, keeps, "moved {moved} m");
        }
    }
}
