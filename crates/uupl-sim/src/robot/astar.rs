//! A* on an 8-connected grid of cells with a non-negative cost per cell.
//!
//! Moving from cell `a` to a neighbour `b` costs
//! `step * (length_weight + importance_weight * (c(a) + c(b)) / 2)`, where `step` is the
//! Euclidean distance between the cell centres (1 or sqrt 2 cells, times the cell size),
//! i.e. the path length plus the importance integrated along the path (trapezoid rule).
//! Diagonal moves may not cut the corner of an impassable cell. The heuristic
//! `length_weight * distance` is admissible and consistent because the importance term is
//! never negative, so the returned path is optimal.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::RobotError;

/// A rectangular grid over a box, storing a cost per cell (row-major, `y` outer).
///
/// Cell `(i, j)` (column `i`, row `j`) has its centre at
/// `x = x0 + (i + 0.5) * dx`, `y = y0 + (j + 0.5) * dy`. A cell with infinite cost is an
/// obstacle.
///
/// ```
/// use nalgebra::Point2;
/// use uupl_sim::robot::astar::{CostGrid, CostWeights};
/// let inf = f64::INFINITY;
/// // 3 x 2 cells of size 1; a wall in the middle of the bottom row.
/// let grid = CostGrid::new(3, 2, [(0.0, 3.0), (0.0, 2.0)], vec![0.0, inf, 0.0, 0.0, 0.0, 0.0])?;
/// let path = grid.plan(Point2::new(0.5, 0.5), Point2::new(2.5, 0.5), CostWeights::default())?;
/// assert_eq!(path.cells, vec![(0, 0), (0, 1), (1, 1), (2, 1), (2, 0)]); // no corner cutting
/// assert!((path.cost - 4.0).abs() < 1e-12);
/// assert!(grid.plan(Point2::new(9.0, 0.5), Point2::new(2.5, 0.5), CostWeights::default()).is_err());
/// # Ok::<(), uupl_sim::robot::RobotError>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct CostGrid {
    nx: usize,
    ny: usize,
    bounds: [(f64, f64); 2],
    cost: Vec<f64>,
}

/// A planned path: the cells visited and their centres.
#[derive(Debug, Clone, PartialEq)]
pub struct GridPath {
    /// `(column, row)` of each cell from start to goal.
    pub cells: Vec<(usize, usize)>,
    /// Centre of each cell in world coordinates.
    pub points: Vec<nalgebra::Point2<f64>>,
    /// Total cost (the quantity A* minimised).
    pub cost: f64,
}

/// Weights of the planning cost: per unit length, and per unit of importance times length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostWeights {
    /// Weight of path length.
    pub length: f64,
    /// Weight of importance integrated along the path.
    pub importance: f64,
}

impl Default for CostWeights {
    /// Length 1, importance 10: with importance normalised to `[0, 1]`, crossing the most
    /// important spot costs as much as an 11-fold longer path.
    fn default() -> Self {
        Self {
            length: 1.0,
            importance: 10.0,
        }
    }
}

impl CostGrid {
    /// A grid of `nx x ny` cells over `bounds = [(x_lo, x_hi), (y_lo, y_hi)]` with the
    /// given costs (`nx * ny` values, row-major with `y` outer). Costs must be
    /// non-negative; `+inf` marks an obstacle; NaN is an error.
    pub fn new(
        nx: usize,
        ny: usize,
        bounds: [(f64, f64); 2],
        cost: Vec<f64>,
    ) -> Result<Self, RobotError> {
        if nx == 0 || ny == 0 {
            return Err(RobotError::EmptyGrid { nx, ny });
        }
        for (axis, &(lo, hi)) in bounds.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi && (hi - lo).is_finite()) {
                return Err(RobotError::InvalidBounds { axis, lo, hi });
            }
        }
        if cost.len() != nx * ny {
            return Err(RobotError::Shape {
                what: "cost",
                expected: nx * ny,
                got: cost.len(),
            });
        }
        if let Some(k) = cost.iter().position(|c| c.is_nan() || *c < 0.0) {
            return Err(RobotError::BadValue {
                what: "cost",
                index: k,
                value: cost[k],
            });
        }
        Ok(Self {
            nx,
            ny,
            bounds,
            cost,
        })
    }

    /// Columns and rows.
    #[must_use]
    pub fn shape(&self) -> (usize, usize) {
        (self.nx, self.ny)
    }

    /// The box covered.
    #[must_use]
    pub fn bounds(&self) -> [(f64, f64); 2] {
        self.bounds
    }

    /// Cost of cell `(i, j)`.
    #[must_use]
    pub fn cost(&self, i: usize, j: usize) -> f64 {
        self.cost[j * self.nx + i]
    }

    fn cell_size(&self) -> (f64, f64) {
        let [(x0, x1), (y0, y1)] = self.bounds;
        ((x1 - x0) / self.nx as f64, (y1 - y0) / self.ny as f64)
    }

    /// Centre of cell `(i, j)`.
    #[must_use]
    pub fn centre(&self, i: usize, j: usize) -> nalgebra::Point2<f64> {
        let (dx, dy) = self.cell_size();
        nalgebra::Point2::new(
            self.bounds[0].0 + (i as f64 + 0.5) * dx,
            self.bounds[1].0 + (j as f64 + 0.5) * dy,
        )
    }

    /// The cell containing `p` (the upper edges belong to the last cell); an error names
    /// the point when it lies outside the box or is not finite.
    pub fn cell_of(
        &self,
        what: &'static str,
        p: nalgebra::Point2<f64>,
    ) -> Result<(usize, usize), RobotError> {
        let [(x0, x1), (y0, y1)] = self.bounds;
        if !(p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1) {
            return Err(RobotError::OutsideMap {
                what,
                x: p.x,
                y: p.y,
                bounds: self.bounds,
            });
        }
        let (dx, dy) = self.cell_size();
        let i = (((p.x - x0) / dx) as usize).min(self.nx - 1);
        let j = (((p.y - y0) / dy) as usize).min(self.ny - 1);
        Ok((i, j))
    }

    fn step_cost(&self, a: usize, b: usize, len: f64, w: CostWeights) -> f64 {
        len * (w.length + w.importance * 0.5 * (self.cost[a] + self.cost[b]))
    }

    /// The cost of an arbitrary cell sequence under `weights` (consecutive cells must be
    /// neighbours), e.g. to price a path planned on one map under another.
    pub fn path_cost(
        &self,
        cells: &[(usize, usize)],
        weights: CostWeights,
    ) -> Result<f64, RobotError> {
        let (dx, dy) = self.cell_size();
        let mut total = 0.0;
        for w in cells.windows(2) {
            let ((i0, j0), (i1, j1)) = (w[0], w[1]);
            if i0 >= self.nx || i1 >= self.nx || j0 >= self.ny || j1 >= self.ny {
                return Err(RobotError::NotNeighbours { a: w[0], b: w[1] });
            }
            let (di, dj) = (i0.abs_diff(i1), j0.abs_diff(j1));
            if di > 1 || dj > 1 || di + dj == 0 {
                return Err(RobotError::NotNeighbours { a: w[0], b: w[1] });
            }
            let len = ((di as f64 * dx).powi(2) + (dj as f64 * dy).powi(2)).sqrt();
            total += self.step_cost(j0 * self.nx + i0, j1 * self.nx + i1, len, weights);
        }
        Ok(total)
    }

    /// The cheapest path from the cell containing `start` to the cell containing `goal`.
    pub fn plan(
        &self,
        start: nalgebra::Point2<f64>,
        goal: nalgebra::Point2<f64>,
        weights: CostWeights,
    ) -> Result<GridPath, RobotError> {
        if !(weights.length > 0.0
            && weights.length.is_finite()
            && weights.importance >= 0.0
            && weights.importance.is_finite())
        {
            return Err(RobotError::Parameter {
                name: "weights",
                reason: format!(
                    "need length > 0 and importance >= 0, got {} and {}",
                    weights.length, weights.importance
                ),
            });
        }
        // Step costs must stay finite for every passable cell (else a large finite cost
        // would look like a wall).
        let (dx, dy) = self.cell_size();
        let worst = self
            .cost
            .iter()
            .copied()
            .filter(|c| c.is_finite())
            .fold(0.0, f64::max);
        if !((dx * dx + dy * dy).sqrt() * (weights.length + weights.importance * worst)).is_finite()
        {
            return Err(RobotError::Parameter {
                name: "cost",
                reason: format!(
                    "weighted step costs overflow (largest cost {worst:?}, importance weight {:?})",
                    weights.importance
                ),
            });
        }
        let s = self.cell_of("start", start)?;
        let g = self.cell_of("goal", goal)?;
        let idx = |(i, j): (usize, usize)| j * self.nx + i;
        for (what, c) in [("start", s), ("goal", g)] {
            if self.cost[idx(c)].is_infinite() {
                return Err(RobotError::Blocked { what, cell: c });
            }
        }
        let goal_c = self.centre(g.0, g.1);
        let h = |i: usize, j: usize| weights.length * (self.centre(i, j) - goal_c).norm();
        let n = self.nx * self.ny;
        let mut best = vec![f64::INFINITY; n];
        let mut parent = vec![usize::MAX; n];
        let mut closed = vec![false; n];
        let mut open = BinaryHeap::new();
        best[idx(s)] = 0.0;
        open.push(Node {
            f: h(s.0, s.1),
            g: 0.0,
            cell: idx(s),
        });
        while let Some(Node { g: gc, cell, .. }) = open.pop() {
            if closed[cell] {
                continue;
            }
            closed[cell] = true;
            if cell == idx(g) {
                break;
            }
            let (i, j) = (cell % self.nx, cell / self.nx);
            for (di, dj) in NEIGHBOURS {
                let (ni, nj) = (i as isize + di, j as isize + dj);
                if ni < 0 || nj < 0 || ni >= self.nx as isize || nj >= self.ny as isize {
                    continue;
                }
                let (ni, nj) = (ni as usize, nj as usize);
                let nb = nj * self.nx + ni;
                if closed[nb] || self.cost[nb].is_infinite() {
                    continue;
                }
                if di != 0 && dj != 0 {
                    // no corner cutting past obstacles
                    let side_a = j * self.nx + ni;
                    let side_b = nj * self.nx + i;
                    if self.cost[side_a].is_infinite() || self.cost[side_b].is_infinite() {
                        continue;
                    }
                }
                let len = ((di.unsigned_abs() as f64 * dx).powi(2)
                    + (dj.unsigned_abs() as f64 * dy).powi(2))
                .sqrt();
                let cand = gc + self.step_cost(cell, nb, len, weights);
                if cand < best[nb] {
                    best[nb] = cand;
                    parent[nb] = cell;
                    open.push(Node {
                        f: cand + h(ni, nj),
                        g: cand,
                        cell: nb,
                    });
                }
            }
        }
        let goal_idx = idx(g);
        if !best[goal_idx].is_finite() {
            return Err(RobotError::Unreachable { start: s, goal: g });
        }
        let mut cells = vec![g];
        let mut c = goal_idx;
        while c != idx(s) {
            c = parent[c];
            cells.push((c % self.nx, c / self.nx));
        }
        cells.reverse();
        let points = cells.iter().map(|&(i, j)| self.centre(i, j)).collect();
        Ok(GridPath {
            cells,
            points,
            cost: best[goal_idx],
        })
    }
}

const NEIGHBOURS: [(isize, isize); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
];

/// Open-list entry ordered by smallest `f`, ties by largest `g` (deeper first), then cell.
#[derive(Debug, Clone, Copy)]
struct Node {
    f: f64,
    g: f64,
    cell: usize,
}

impl PartialEq for Node {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Node {}
impl PartialOrd for Node {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Node {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .f
            .total_cmp(&self.f)
            .then(self.g.total_cmp(&other.g))
            .then(other.cell.cmp(&self.cell))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;

    fn grid(nx: usize, ny: usize, cost: Vec<f64>) -> CostGrid {
        CostGrid::new(nx, ny, [(0.0, nx as f64), (0.0, ny as f64)], cost).unwrap()
    }

    /// Dijkstra over every simple path is too many; brute force over all cell sequences
    /// is replaced by Bellman-Ford relaxation (an independent shortest-path algorithm).
    fn bellman_ford(g: &CostGrid, s: (usize, usize), t: (usize, usize), w: CostWeights) -> f64 {
        let (nx, ny) = g.shape();
        let mut d = vec![f64::INFINITY; nx * ny];
        d[s.1 * nx + s.0] = 0.0;
        for _ in 0..nx * ny {
            let mut changed = false;
            for j in 0..ny {
                for i in 0..nx {
                    let a = j * nx + i;
                    if !d[a].is_finite() {
                        continue;
                    }
                    for (di, dj) in NEIGHBOURS {
                        let (ni, nj) = (i as isize + di, j as isize + dj);
                        if ni < 0 || nj < 0 || ni >= nx as isize || nj >= ny as isize {
                            continue;
                        }
                        let (ni, nj) = (ni as usize, nj as usize);
                        let b = nj * nx + ni;
                        if g.cost[b].is_infinite()
                            || (di != 0
                                && dj != 0
                                && (g.cost(ni, j).is_infinite() || g.cost(i, nj).is_infinite()))
                        {
                            continue;
                        }
                        let c = d[a] + g.path_cost(&[(i, j), (ni, nj)], w).unwrap();
                        if c < d[b] - 1e-12 {
                            d[b] = c;
                            changed = true;
                        }
                    }
                }
            }
            if !changed {
                break;
            }
        }
        d[t.1 * nx + t.0]
    }

    #[test]
    fn straight_line_on_a_free_grid() {
        let g = grid(5, 1, vec![0.0; 5]);
        let p = g
            .plan(
                Point2::new(0.5, 0.5),
                Point2::new(4.5, 0.5),
                CostWeights::default(),
            )
            .unwrap();
        assert_eq!(p.cells, vec![(0, 0), (1, 0), (2, 0), (3, 0), (4, 0)]);
        assert!((p.cost - 4.0).abs() < 1e-12);
    }

    #[test]
    fn goes_around_a_wall_and_an_expensive_patch() {
        // 5 x 5, a wall in column 2 except the top row; an expensive cell on the detour.
        let inf = f64::INFINITY;
        #[rustfmt::skip]
        let cost = vec![
            0.0, 0.0, inf, 0.0, 0.0,
            0.0, 0.0, inf, 0.0, 0.0,
            0.0, 0.0, inf, 0.0, 0.0,
            0.0, 0.0, inf, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let g = grid(5, 5, cost);
        let w = CostWeights::default();
        let p = g
            .plan(Point2::new(0.5, 0.5), Point2::new(4.5, 0.5), w)
            .unwrap();
        assert!(p.cells.contains(&(2, 4)), "{:?}", p.cells);
        // path: up the left side, across the top gap, down the right side
        let expected = bellman_ford(&g, (0, 0), (4, 0), w);
        assert!((p.cost - expected).abs() < 1e-9, "{} vs {expected}", p.cost);
        assert!((g.path_cost(&p.cells, w).unwrap() - p.cost).abs() < 1e-9);
    }

    #[test]
    fn matches_bellman_ford_on_random_grids() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..30 {
            let (nx, ny) = (rng.random_range(2..9), rng.random_range(2..9));
            let cost: Vec<f64> = (0..nx * ny)
                .map(|_| {
                    if rng.random_bool(0.15) {
                        f64::INFINITY
                    } else {
                        rng.random_range(0.0..1.0)
                    }
                })
                .collect();
            let mut cost = cost;
            cost[0] = 0.2;
            cost[nx * ny - 1] = 0.3;
            let g = grid(nx, ny, cost);
            let w = CostWeights {
                length: 1.0,
                importance: rng.random_range(0.0..20.0),
            };
            let expected = bellman_ford(&g, (0, 0), (nx - 1, ny - 1), w);
            let got = g.plan(
                Point2::new(0.5, 0.5),
                Point2::new(nx as f64 - 0.5, ny as f64 - 0.5),
                w,
            );
            match got {
                Ok(p) => {
                    assert!(
                        (p.cost - expected).abs() < 1e-9,
                        "case {case}: {} vs {expected}",
                        p.cost
                    );
                    assert!((g.path_cost(&p.cells, w).unwrap() - p.cost).abs() < 1e-9);
                }
                Err(RobotError::Unreachable { .. }) => {
                    assert!(expected.is_infinite(), "case {case}")
                }
                Err(e) => panic!("case {case}: {e}"),
            }
        }
    }

    #[test]
    fn non_square_cells_use_euclidean_steps() {
        // 2 x 2 cells of 10 x 0.5: the diagonal step is sqrt(100 + 0.25) long.
        let g = CostGrid::new(2, 2, [(0.0, 20.0), (0.0, 1.0)], vec![0.0; 4]).unwrap();
        let w = CostWeights {
            length: 1.0,
            importance: 3.0,
        };
        let p = g
            .plan(Point2::new(5.0, 0.25), Point2::new(15.0, 0.75), w)
            .unwrap();
        assert_eq!(p.cells, vec![(0, 0), (1, 1)]);
        assert!((p.cost - 100.25f64.sqrt()).abs() < 1e-12);
        // With cost 1 on the goal cell the step costs length * (1 + 3 * 0.5).
        let g = CostGrid::new(2, 2, [(0.0, 20.0), (0.0, 1.0)], vec![0.0, 0.0, 0.0, 1.0]).unwrap();
        let p = g
            .plan(Point2::new(5.0, 0.25), Point2::new(15.0, 0.75), w)
            .unwrap();
        // Entering the goal cell costs (1 + 3 * 0.5) per unit length, so the short
        // vertical step enters it: across (10, free), then up (0.5 * 2.5) = 11.25, less
        // than the diagonal's 2.5 * sqrt(100.25) = 25.03.
        assert_eq!(p.cells, vec![(0, 0), (1, 0), (1, 1)]);
        assert!((p.cost - 11.25).abs() < 1e-12);
    }

    #[test]
    fn bad_input_is_an_error() {
        let inf = f64::INFINITY;
        assert!(matches!(
            CostGrid::new(0, 3, [(0.0, 1.0), (0.0, 1.0)], vec![]),
            Err(RobotError::EmptyGrid { .. })
        ));
        assert!(matches!(
            CostGrid::new(
                2,
                2,
                [(0.0, 1.0), (0.0, 1.0)],
                vec![0.0, f64::NAN, 0.0, 0.0]
            ),
            Err(RobotError::BadValue { index: 1, .. })
        ));
        assert!(matches!(
            CostGrid::new(2, 2, [(0.0, 1.0), (0.0, 1.0)], vec![0.0; 3]),
            Err(RobotError::Shape { .. })
        ));
        assert!(CostGrid::new(2, 2, [(1.0, 0.0), (0.0, 1.0)], vec![0.0; 4]).is_err());
        assert!(CostGrid::new(2, 2, [(-1e308, 1e308), (0.0, 1.0)], vec![0.0; 4]).is_err());
        let huge = grid(3, 1, vec![0.0, 1e308, 0.0]);
        assert!(matches!(
            huge.plan(
                Point2::new(0.5, 0.5),
                Point2::new(2.5, 0.5),
                CostWeights::default()
            ),
            Err(RobotError::Parameter { name: "cost", .. })
        ));
        let g = grid(3, 1, vec![0.0, inf, 0.0]);
        let w = CostWeights::default();
        assert!(matches!(
            g.plan(Point2::new(0.5, 0.5), Point2::new(2.5, 0.5), w),
            Err(RobotError::Unreachable { .. })
        ));
        assert!(matches!(
            g.plan(Point2::new(-0.5, 0.5), Point2::new(2.5, 0.5), w),
            Err(RobotError::OutsideMap { what: "start", .. })
        ));
        assert!(matches!(
            g.plan(Point2::new(0.5, 0.5), Point2::new(f64::NAN, 0.5), w),
            Err(RobotError::OutsideMap { what: "goal", .. })
        ));
        assert!(matches!(
            g.plan(Point2::new(1.5, 0.5), Point2::new(2.5, 0.5), w),
            Err(RobotError::Blocked { what: "start", .. })
        ));
    }
}
