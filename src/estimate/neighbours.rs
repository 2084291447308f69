//! The nearest readings within a radius of each reading, for the outlier screen.
//!
//! Two searches that give the same answer, equally distant readings at the cut kept in
//! reading order. Readings sorted by grid cell (cells one radius wide, so a
//! neighbour lies in the 3 x 3 cells around a reading) answer most queries with a scan of a
//! few dozen readings: on a Table-I survey that was a third of the k-d tree's time
//! (measured, `estimate::outliers` on 400 readings). Where readings crowd (a detector parked
//! for hours), a scan would be quadratic, so a query whose cells hold more than
//! `SCAN_AT_MOST` readings asks a k-d tree instead.
//!
//! The tree holds each position once, with the readings taken there (`Spots`): a survey
//! that reads its spots again every pass has the same few hundred positions however long it
//! runs. Over every reading, a spot read 150 times put 150 equal points in the tree, and the
//! screen took 4.3 us a reading at 50,000 readings (215 ms), which a live stream paid at
//! every time-step boundary (issue 14's survey read for 150 passes streamed at 1,470
//! readings/s, against 15,600 replayed).

use std::num::NonZero;

use kiddo::SquaredEuclidean;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use kiddo::traits::DistanceMetric;

/// A query scans the grid only when its 3 x 3 cells hold at most this many readings.
const SCAN_AT_MOST: usize = 256;

/// Readings by position, for "the nearest `keep` within `radius`" queries.
pub struct Neighbourhood {
    points: Vec<[f64; 3]>,
    radius: f64,
    keep: usize,
    /// `(row, column, reading)` of every reading, sorted: a row's cells are one run.
    cells: Vec<(i64, i64, u32)>,
    origin: [f64; 2],
    per_cell: f64,
    /// Where each cell's run of `cells` starts, row by row, when the grid is small enough.
    starts: Option<CellStarts>,
    /// Built on the first query that needs it: most surveys never do.
    spots: std::cell::OnceCell<Spots>,
}

/// The readings' distinct positions in a k-d tree, and the readings taken at each, in
/// index order.
struct Spots {
    tree: ImmutableKdTree<f64, u32, 3, 32>,
    /// `readings[starts[s]..starts[s + 1]]` were taken at spot `s`.
    starts: Vec<usize>,
    readings: Vec<u32>,
}

impl Spots {
    fn of(points: &[[f64; 3]]) -> Spots {
        // Equal positions by their bits (a -0.0 beside a 0.0 makes two spots at distance 0,
        // which a query takes as it takes any two equally distant spots).
        let bits = |i: u32| points[i as usize].map(f64::to_bits);
        let mut readings: Vec<u32> = (0..points.len() as u32).collect();
        readings.sort_unstable_by_key(|&i| (bits(i), i));
        let mut starts = Vec::new();
        let mut at = Vec::new();
        for (k, &i) in readings.iter().enumerate() {
            if k == 0 || bits(readings[k - 1]) != bits(i) {
                starts.push(k);
                at.push(points[i as usize]);
            }
        }
        starts.push(readings.len());
        Spots {
            tree: ImmutableKdTree::new_from_slice(&at),
            starts,
            readings,
        }
    }

    fn readings_at(&self, spot: u32) -> &[u32] {
        let s = spot as usize;
        &self.readings[self.starts[s]..self.starts[s + 1]]
    }
}

impl Neighbourhood {
    /// Index `points` for queries of the nearest `keep` within `radius` (3-D distance).
    pub fn new(points: Vec<[f64; 3]>, radius: f64, keep: usize) -> Neighbourhood {
        let origin = [0, 1].map(|d| points.iter().map(|p| p[d]).fold(f64::INFINITY, f64::min));
        // A hair wider than the radius, so that rounding in the division can never put a
        // neighbour two cells away.
        let per_cell = 1.0 / (radius * (1.0 + 1e-6));
        let mut n = Neighbourhood {
            points,
            radius,
            keep,
            cells: Vec::new(),
            origin,
            per_cell,
            starts: None,
            spots: std::cell::OnceCell::new(),
        };
        let mut cells: Vec<(i64, i64, u32)> = (0..n.points.len())
            .map(|i| {
                let (row, column) = n.cell_of(i);
                (row, column, i as u32)
            })
            .collect();
        cells.sort_unstable();
        n.starts = CellStarts::of(&cells);
        n.cells = cells;
        n
    }

    /// Row and column of point `i`'s cell (saturating far out, which only widens a scan).
    fn cell_of(&self, i: usize) -> (i64, i64) {
        let p = self.points[i];
        let at = |d: usize| ((p[d] - self.origin[d]) * self.per_cell).floor() as i64;
        (at(1), at(0))
    }

    /// The nearest `keep` points within `radius` of point `i`, other than `i`, with their
    /// distances, into `out` (in no order).
    pub fn of(&self, i: usize, out: &mut Vec<(f64, usize)>) {
        out.clear();
        if !self.scan(i, out) {
            out.clear();
            self.ask_tree(i, out);
        }
    }

    /// The grid's answer, or `false` when the tree must give it: the cells hold too many
    /// readings to scan. When more than `keep` are in range, the nearest `keep` are kept,
    /// equally distant ones by their order (the lowest index first). (The tree was asked
    /// then, for its choice among ties: a survey that reads each spot ten times finds ~90
    /// readings in range, and on a 20 m yard at 800 readings the screen took 4 ms, which a
    /// live stream waits for at every time-step boundary.)
    fn scan(&self, i: usize, out: &mut Vec<(f64, usize)>) -> bool {
        let (row, column) = self.cell_of(i);
        let runs: [std::ops::Range<usize>; 3] = [-1, 0, 1].map(|dr| {
            let r = row.saturating_add(dr);
            match &self.starts {
                Some(starts) => starts.run(r, column),
                None => self.searched_run(r, column),
            }
        });
        if runs.iter().map(|r| r.len()).sum::<usize>() > SCAN_AT_MOST {
            return false;
        }
        let q = self.points[i];
        let r2 = self.radius * self.radius;
        for &(_, _, j) in runs.into_iter().flat_map(|r| &self.cells[r]) {
            let j = j as usize;
            // The tree's distance, term by term, so both searches draw the same line.
            let d2 = SquaredEuclidean::dist(&q, &self.points[j]);
            if d2 <= r2 && j != i {
                out.push((d2.sqrt(), j));
            }
        }
        keep_nearest(out, self.keep);
        true
    }

    /// The run of `cells` in row `row`, columns `column - 1` to `column + 1`, by binary
    /// search.
    fn searched_run(&self, row: i64, column: i64) -> std::ops::Range<usize> {
        let from = (row, column.saturating_sub(1), 0);
        let to = (row, column.saturating_add(1), u32::MAX);
        self.cells.partition_point(|c| *c < from)..self.cells.partition_point(|c| *c <= to)
    }

    /// The tree's answer, the same as the scan's: the nearest spots until they hold `keep`
    /// readings other than `i`, and of the spots at the distance that reaches it, the
    /// earliest readings (each spot's are in reading order). The tree's own cut among equal
    /// distances was its own, and a crowd too large to scan got other neighbours than the
    /// scan would have given it.
    fn ask_tree(&self, i: usize, out: &mut Vec<(f64, usize)>) {
        let Some(wanted) = NonZero::new(self.keep + 1) else {
            return;
        };
        let spots = self.spots.get_or_init(|| Spots::of(&self.points));
        let q = &self.points[i];
        let r2 = self.radius * self.radius;
        // `keep + 1` spots hold at least `keep` readings besides `i`.
        let nearest = spots
            .tree
            .nearest_n_within::<SquaredEuclidean>(q, r2, wanted, true);
        let mut held = 0;
        let cut = nearest.iter().find_map(|n| {
            let at = spots.readings_at(n.item);
            held += at.len() - usize::from(at.binary_search(&(i as u32)).is_ok());
            (held >= self.keep).then_some(n.distance)
        });
        // More spots than the tree gave may lie at the cut's distance: all of them.
        let last = nearest.last().map(|n| n.distance);
        let spots_in = match cut {
            Some(d) if nearest.len() == wanted.get() && last == Some(d) => {
                spots.tree.within_unsorted::<SquaredEuclidean>(q, d)
            }
            Some(d) => nearest.into_iter().filter(|n| n.distance <= d).collect(),
            None => nearest,
        };
        for n in spots_in {
            let at = spots.readings_at(n.item);
            // At the cut no more than the earliest `keep` besides `i` can be kept.
            let at = if cut == Some(n.distance) {
                &at[..at.len().min(self.keep + 1)]
            } else {
                at
            };
            let d = n.distance.sqrt();
            out.extend(at.iter().map(|&j| (d, j as usize)).filter(|&(_, j)| j != i));
        }
        keep_nearest(out, self.keep);
    }
}

/// Cells a `CellStarts` may have per reading (and a few more for small surveys): a track
/// tens of kilometres long has millions of cells one radius wide, nearly all empty, and
/// keeps the binary searches.
const CELLS_PER_READING: usize = 4;

/// The start of each cell's run in the sorted `cells`, for a grid of `columns` by `rows`
/// cells: a query's three runs are then three lookups, where the binary searches over
/// every reading were a fifth of the outlier screen (perf), which a live stream waits for at
/// every time-step boundary. The runs are the same either way.
struct CellStarts {
    columns: i64,
    rows: i64,
    /// `starts[row * columns + column]`, and the end of the last cell after them.
    starts: Vec<usize>,
}

impl CellStarts {
    /// The starts of `cells` (sorted, rows and columns from 0), or `None` when the grid
    /// would have too many cells.
    fn of(cells: &[(i64, i64, u32)]) -> Option<CellStarts> {
        // Saturating: a reading far out is in a cell near `i64::MAX` (`cell_of`).
        let rows = cells.last().map_or(0, |c| c.0).saturating_add(1);
        let columns = cells
            .iter()
            .map(|c| c.1)
            .max()
            .unwrap_or(0)
            .saturating_add(1);
        let most = (CELLS_PER_READING * cells.len() + 64) as i64;
        if cells.first().is_some_and(|c| c.0 < 0) || cells.iter().any(|c| c.1 < 0) {
            return None;
        }
        let count = rows.checked_mul(columns).filter(|&n| n <= most)? as usize;
        let mut starts = vec![0; count + 1];
        for &(row, column, _) in cells {
            starts[(row * columns + column) as usize + 1] += 1;
        }
        for k in 0..count {
            starts[k + 1] += starts[k];
        }
        Some(CellStarts {
            columns,
            rows,
            starts,
        })
    }

    /// The run of `cells` in row `row`, columns `column - 1` to `column + 1` (empty off the
    /// grid).
    fn run(&self, row: i64, column: i64) -> std::ops::Range<usize> {
        let (first, last) = ((column - 1).max(0), (column + 1).min(self.columns - 1));
        if row < 0 || row >= self.rows || first > last {
            return 0..0;
        }
        let at = |c: i64| (row * self.columns + c) as usize;
        self.starts[at(first)]..self.starts[at(last) + 1]
    }
}

/// The `keep` nearest of `found`, equally distant ones by index (in no order).
fn keep_nearest(found: &mut Vec<(f64, usize)>, keep: usize) {
    if found.len() > keep {
        found.select_nth_unstable_by(keep.saturating_sub(1), |a, b| {
            a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
        });
        found.truncate(keep);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    type Found = Vec<(f64, usize)>;

    fn sorted(mut v: Found) -> Found {
        v.sort_by_key(|p| p.1);
        v
    }

    /// Every point's neighbours by both searches.
    fn both(n: &Neighbourhood) -> Vec<(Found, Found)> {
        (0..n.points.len())
            .map(|i| {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                n.of(i, &mut a);
                n.ask_tree(i, &mut b);
                (sorted(a), sorted(b))
            })
            .collect()
    }

    #[test]
    fn the_cell_starts_give_the_runs_the_binary_search_gives_and_only_for_a_small_grid() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        // A survey's square with empty cells among the readings, and its edges.
        let square: Vec<[f64; 3]> = (0..300)
            .map(|_| {
                [
                    rng.random_range(0.0..40.0),
                    rng.random_range(0.0..25.0),
                    1.0,
                ]
            })
            .collect();
        let n = Neighbourhood::new(square, 3.0, 48);
        let starts = n.starts.as_ref().expect("a small grid has its cell starts");
        for i in 0..n.points.len() {
            let (row, column) = n.cell_of(i);
            for r in [row - 1, row, row + 1] {
                let (got, want) = (starts.run(r, column), n.searched_run(r, column));
                assert_eq!(n.cells[got], n.cells[want], "{r} {column}");
            }
        }
        // Off the grid on every side: nothing.
        for (row, column) in [(-1, 0), (starts.rows, 0), (0, starts.columns + 1)] {
            assert!(starts.run(row, column).is_empty());
        }
        // A reading as far out as a cell index goes: binary searches, no overflow.
        let far = vec![[0.0, 0.0, 1.0], [1e300, 1e300, 1.0]];
        assert!(Neighbourhood::new(far, 3.0, 48).starts.is_none());
        // A long track, a cell in millions holding a reading: binary searches.
        let track: Vec<[f64; 3]> = (0..200)
            .map(|k| [k as f64 * 150.0, k as f64 * 90.0, 1.0])
            .collect();
        assert!(Neighbourhood::new(track, 3.0, 48).starts.is_none());
    }

    #[test]
    fn the_grid_and_the_tree_find_the_same_neighbours() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // A 2 m grid read four times, points on cell edges and at exactly the radius,
        // a crowd of one spot, and far-off points.
        let mut points = Vec::new();
        for pass in 0..4 {
            for k in 0..100 {
                let jitter = if pass == 3 {
                    0.0
                } else {
                    rng.random_range(-0.2..0.2)
                };
                points.push([(k % 10) as f64 * 2.0 + jitter, (k / 10) as f64 * 2.0, 1.0]);
            }
        }
        points.extend([[3.0, 0.0, 1.0], [6.0, 0.0, 1.0], [6.0, 3.0, 1.0]]);
        points.extend((0..400).map(|_| [30.0, 30.0 + rng.random_range(0.0..0.5), 1.0]));
        // More in range than a query keeps, in cells the grid still scans.
        points.extend((0..100).map(|_| {
            let mut at = || rng.random_range(50.0..51.0);
            [at(), at(), 1.0]
        }));
        points.extend((0..50).map(|_| [rng.random_range(-1e4..1e4), 5.0, 0.5]));
        let n = Neighbourhood::new(points, 3.0, 48);
        let mut scanned = 0;
        for (i, (grid, tree)) in both(&n).into_iter().enumerate() {
            assert_eq!(grid, tree, "point {i}");
            scanned += usize::from(n.scan(i, &mut Vec::new()));
        }
        // Both searches answered some queries.
        assert!(
            (400..n.points.len()).contains(&scanned),
            "{scanned} scanned"
        );
    }

    #[test]
    fn the_tree_keeps_the_earliest_readings_of_a_crowded_spot_as_the_scan_does() {
        // 300 readings of one spot (too many to scan), then 40 of a spot 2 m away.
        let mut points = vec![[4.0, 4.0, 1.0]; 300];
        points.extend([[6.0, 4.0, 1.0]; 40]);
        let n = Neighbourhood::new(points, 3.0, 48);
        assert!(!n.scan(0, &mut Vec::new()), "the crowd is scanned");
        let mut found = Vec::new();
        n.of(0, &mut found);
        assert_eq!(
            sorted(found.clone()),
            (1..=48).map(|j| (0.0, j)).collect::<Found>()
        );
        n.of(299, &mut found);
        assert_eq!(
            sorted(found.clone()),
            (0..48).map(|j| (0.0, j)).collect::<Found>()
        );
        // From the far spot: its own 39 other readings, then the first 9 of the crowd.
        n.of(339, &mut found);
        let mut wanted: Found = (0..9).map(|j| (2.0, j)).collect();
        wanted.extend((300..339).map(|j| (0.0, j)));
        assert_eq!(sorted(found), wanted);
    }

    #[test]
    fn spots_tied_at_the_cut_give_the_tree_the_earliest_readings_of_them_all() {
        // A spot read 10 times in the middle of four spots exactly 2 m away, read 20 times
        // each, in turn: the 48 kept are its 9 others and the earliest 39 of the ring.
        let ring = [
            [6.0, 4.0, 1.0],
            [2.0, 4.0, 1.0],
            [4.0, 6.0, 1.0],
            [4.0, 2.0, 1.0],
        ];
        let mut points = vec![[4.0, 4.0, 1.0]; 10];
        for _ in 0..20 {
            points.extend(ring);
        }
        // Far off, so that the tree holds more spots than a query asks for.
        points.extend((0..60).map(|k| [100.0 + 7.0 * k as f64, 50.0, 1.0]));
        let n = Neighbourhood::new(points, 3.0, 48);
        for i in [0, 9, 10, 12, 89] {
            let (mut scanned, mut asked) = (Vec::new(), Vec::new());
            assert!(n.scan(i, &mut scanned));
            n.ask_tree(i, &mut asked);
            assert_eq!(sorted(asked), sorted(scanned), "reading {i}");
        }
        let mut found = Vec::new();
        n.ask_tree(0, &mut found);
        let mut wanted: Found = (1..10).map(|j| (0.0, j)).collect();
        wanted.extend((10..49).map(|j| (2.0, j)));
        assert_eq!(sorted(found), wanted);
        // Keeping 3, the tree's 4 nearest spots end inside the ring, which it cuts as it
        // will: the earliest 3 of the ring are kept whichever order it was read in.
        for turn in 0..4 {
            let mut points = vec![[4.0, 4.0, 1.0]];
            points.extend((0..4).map(|k| ring[(k + turn) % 4]));
            let n = Neighbourhood::new(points, 3.0, 3);
            let mut found = Vec::new();
            n.ask_tree(0, &mut found);
            assert_eq!(sorted(found), [(2.0, 1), (2.0, 2), (2.0, 3)], "turn {turn}");
        }
    }

    #[test]
    fn a_spot_read_more_often_than_a_query_keeps_gives_the_earliest_readings_of_it() {
        // 60 readings of one spot, and 20 of a spot 2 m away (after them).
        let mut points = vec![[4.0, 4.0, 1.0]; 60];
        points.extend([[6.0, 4.0, 1.0]; 20]);
        let n = Neighbourhood::new(points, 3.0, 48);
        let mut found = Vec::new();
        assert!(n.scan(0, &mut found));
        assert_eq!(
            sorted(found.clone()),
            (1..=48).map(|j| (0.0, j)).collect::<Found>()
        );
        // From the far spot: its own 19 readings, then the first 29 of the other spot.
        n.of(79, &mut found);
        let mut wanted: Found = (0..29).map(|j| (2.0, j)).collect();
        wanted.extend((60..79).map(|j| (0.0, j)));
        assert_eq!(sorted(found), sorted(wanted));
    }

    #[test]
    fn a_point_exactly_one_radius_away_is_a_neighbour() {
        let n = Neighbourhood::new(
            vec![[0.0, 0.0, 1.0], [3.0, 0.0, 1.0], [3.0, 0.1, 1.0]],
            3.0,
            48,
        );
        let mut out = Vec::new();
        n.of(0, &mut out);
        assert_eq!(sorted(out), vec![(3.0, 1)]);
    }

    #[test]
    fn at_most_keep_neighbours_the_nearest_ones() {
        let points: Vec<[f64; 3]> = (0..20).map(|k| [k as f64 * 0.1, 0.0, 0.0]).collect();
        let n = Neighbourhood::new(points, 3.0, 5);
        let mut out = Vec::new();
        n.of(0, &mut out);
        assert_eq!(
            sorted(out).iter().map(|p| p.1).collect::<Vec<_>>(),
            vec![1, 2, 3, 4, 5]
        );
    }
}
