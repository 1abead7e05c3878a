//! Exact assignment and transport solvers for the rig metrics.
//!
//! - [`hungarian`]: minimum-cost one-to-one assignment on a dense `rows x cols` cost matrix (row-major),
//!   the shortest-augmenting-path Hungarian method with row/column potentials, O(n^2 m).
//! - [`uniform_transport`]: the exact optimal transport plan between two uniform discrete measures (masses
//!   1/|A| and 1/|B|), solved as an integer min-cost flow (supply |B| per source, demand |A| per target,
//!   total |A||B|) by successive shortest paths with Dijkstra and potentials. Exact, unlike Sinkhorn.
//!
//! Both are deterministic: ties go to the lowest index. Non-finite costs are treated as [`UNREACHABLE`].

/// Cost substituted for non-finite entries, so a NaN can never stall a solver.
pub const UNREACHABLE: f64 = 1e12;

fn sanitised(c: f64) -> f64 {
    if c.is_finite() {
        c
    } else {
        UNREACHABLE
    }
}

/// Minimum-cost assignment: `result[r]` is the column given to row `r`, `None` for rows left over when
/// `rows > cols`. `cost` has `rows * cols` entries, row-major.
pub fn hungarian(cost: &[f64], rows: usize, cols: usize) -> Vec<Option<usize>> {
    assert_eq!(cost.len(), rows * cols, "cost matrix shape");
    if rows > cols {
        let transposed: Vec<f64> = (0..cols * rows).map(|k| cost[(k % rows) * cols + k / rows]).collect();
        let column_rows = hungarian(&transposed, cols, rows);
        let mut result = vec![None; rows];
        for (c, r) in column_rows.into_iter().enumerate() {
            if let Some(r) = r {
                result[r] = Some(c);
            }
        }
        return result;
    }
    // 1-based arrays; index 0 of the columns is a virtual column holding the row being inserted.
    let at = |r: usize, c: usize| sanitised(cost[(r - 1) * cols + (c - 1)]);
    let mut row_potential = vec![0.0f64; rows + 1];
    let mut col_potential = vec![0.0f64; cols + 1];
    let mut row_of_col = vec![0usize; cols + 1];
    let mut previous_col = vec![0usize; cols + 1];
    for r in 1..=rows {
        row_of_col[0] = r;
        let mut col = 0;
        let mut min_slack = vec![f64::INFINITY; cols + 1];
        let mut used = vec![false; cols + 1];
        loop {
            used[col] = true;
            let row = row_of_col[col];
            let mut delta = f64::INFINITY;
            let mut next_col = 0;
            for c in 1..=cols {
                if used[c] {
                    continue;
                }
                let slack = at(row, c) - row_potential[row] - col_potential[c];
                if slack < min_slack[c] {
                    min_slack[c] = slack;
                    previous_col[c] = col;
                }
                if min_slack[c] < delta {
                    delta = min_slack[c];
                    next_col = c;
                }
            }
            for c in 0..=cols {
                if used[c] {
                    row_potential[row_of_col[c]] += delta;
                    col_potential[c] -= delta;
                } else {
                    min_slack[c] -= delta;
                }
            }
            col = next_col;
            if row_of_col[col] == 0 {
                break;
            }
        }
        while col != 0 {
            let prev = previous_col[col];
            row_of_col[col] = row_of_col[prev];
            col = prev;
        }
    }
    let mut result = vec![None; rows];
    for c in 1..=cols {
        if row_of_col[c] != 0 {
            result[row_of_col[c] - 1] = Some(c - 1);
        }
    }
    result
}

/// An optimal transport plan between uniform measures on `sources` and `targets` points.
#[derive(Debug, Clone, PartialEq)]
pub struct TransportPlan {
    pub sources: usize,
    pub targets: usize,
    /// `mass[i * targets + j]`: mass moved from source i to target j; the whole plan sums to 1.
    pub mass: Vec<f64>,
    /// Sum of mass times cost.
    pub cost: f64,
}

struct Edge {
    to: usize,
    capacity: i64,
    cost: f64,
}

/// Exact optimal transport between uniform measures; `cost` is `sources x targets`, row-major, >= 0.
/// Either side empty gives an empty plan of cost 0.
pub fn uniform_transport(cost: &[f64], sources: usize, targets: usize) -> TransportPlan {
    assert_eq!(cost.len(), sources * targets, "cost matrix shape");
    if sources == 0 || targets == 0 {
        return TransportPlan { sources, targets, mass: vec![0.0; sources * targets], cost: 0.0 };
    }
    // Nodes: 0 = source, 1..=sources, then targets, then the sink. Edge e and e ^ 1 are a residual pair.
    let sink = sources + targets + 1;
    let nodes = sink + 1;
    let mut edges: Vec<Edge> = Vec::with_capacity(2 * (sources * targets + sources + targets));
    let mut adjacency: Vec<Vec<usize>> = vec![Vec::new(); nodes];
    let mut add_edge = |from: usize, to: usize, capacity: i64, cost: f64| {
        adjacency[from].push(edges.len());
        edges.push(Edge { to, capacity, cost });
        adjacency[to].push(edges.len());
        edges.push(Edge { to: from, capacity: 0, cost: -cost });
    };
    let total = (sources * targets) as i64;
    for i in 0..sources {
        add_edge(0, 1 + i, targets as i64, 0.0);
    }
    let first_pair_edge = 2 * sources;
    for i in 0..sources {
        for j in 0..targets {
            add_edge(1 + i, 1 + sources + j, total, sanitised(cost[i * targets + j]).max(0.0));
        }
    }
    for j in 0..targets {
        add_edge(1 + sources + j, sink, sources as i64, 0.0);
    }

    let mut potential = vec![0.0f64; nodes];
    let mut flow = 0;
    while flow < total {
        // Dijkstra on reduced costs (>= 0 up to rounding), stopping once the sink is settled.
        let mut distance = vec![f64::INFINITY; nodes];
        let mut via_edge = vec![usize::MAX; nodes];
        let mut settled = vec![false; nodes];
        distance[0] = 0.0;
        loop {
            let mut u = usize::MAX;
            for v in 0..nodes {
                if !settled[v] && distance[v].is_finite() && (u == usize::MAX || distance[v] < distance[u]) {
                    u = v;
                }
            }
            if u == usize::MAX || u == sink {
                break;
            }
            settled[u] = true;
            for &e in &adjacency[u] {
                let edge = &edges[e];
                if edge.capacity == 0 || settled[edge.to] {
                    continue;
                }
                let reduced = (edge.cost + potential[u] - potential[edge.to]).max(0.0);
                if distance[u] + reduced < distance[edge.to] {
                    distance[edge.to] = distance[u] + reduced;
                    via_edge[edge.to] = e;
                }
            }
        }
        let sink_distance = distance[sink];
        if !sink_distance.is_finite() {
            break; // cannot happen for a complete bipartite graph; guards against a stall
        }
        for v in 0..nodes {
            potential[v] += distance[v].min(sink_distance);
        }
        let mut bottleneck = total - flow;
        let mut v = sink;
        while v != 0 {
            let e = via_edge[v];
            bottleneck = bottleneck.min(edges[e].capacity);
            v = edges[e ^ 1].to;
        }
        let mut v = sink;
        while v != 0 {
            let e = via_edge[v];
            edges[e].capacity -= bottleneck;
            edges[e ^ 1].capacity += bottleneck;
            v = edges[e ^ 1].to;
        }
        flow += bottleneck;
    }
    let mut mass = vec![0.0; sources * targets];
    let mut plan_cost = 0.0;
    for (k, m) in mass.iter_mut().enumerate() {
        let moved = edges[first_pair_edge + 2 * k + 1].capacity;
        *m = moved as f64 / total as f64;
        plan_cost += *m * sanitised(cost[k]).max(0.0);
    }
    TransportPlan { sources, targets, mass, cost: plan_cost }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Minimum over all permutations (rows <= cols, tiny sizes) by brute force.
    fn brute_force(cost: &[f64], rows: usize, cols: usize) -> f64 {
        fn go(cost: &[f64], cols: usize, row: usize, rows: usize, used: &mut Vec<bool>) -> f64 {
            if row == rows {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for c in 0..cols {
                if !used[c] {
                    used[c] = true;
                    best = best.min(cost[row * cols + c] + go(cost, cols, row + 1, rows, used));
                    used[c] = false;
                }
            }
            best
        }
        go(cost, cols, 0, rows, &mut vec![false; cols])
    }

    fn assignment_cost(cost: &[f64], cols: usize, assignment: &[Option<usize>]) -> f64 {
        assignment.iter().enumerate().filter_map(|(r, c)| c.map(|c| cost[r * cols + c])).sum()
    }

    proptest! {
        #[test]
        fn hungarian_matches_brute_force(rows in 1usize..6, cols in 1usize..6, seed in proptest::collection::vec(0.0f64..10.0, 36)) {
            let cost: Vec<f64> = seed[..rows * cols].to_vec();
            let assignment = hungarian(&cost, rows, cols);
            let assigned: Vec<usize> = assignment.iter().flatten().copied().collect();
            prop_assert_eq!(assigned.len(), rows.min(cols));
            let mut distinct = assigned.clone();
            distinct.sort();
            distinct.dedup();
            prop_assert_eq!(distinct.len(), assigned.len());
            let expected = if rows <= cols {
                brute_force(&cost, rows, cols)
            } else {
                let t: Vec<f64> = (0..rows * cols).map(|k| cost[(k % rows) * cols + k / rows]).collect();
                brute_force(&t, cols, rows)
            };
            prop_assert!((assignment_cost(&cost, cols, &assignment) - expected).abs() < 1e-9);
        }

        /// Marginals are uniform, and for equal sizes the plan's cost equals the best assignment's / n
        /// (Birkhoff: an optimal plan between uniform measures of equal size can be a permutation).
        #[test]
        fn transport_has_uniform_marginals_and_optimal_cost(a in 1usize..7, b in 1usize..7, seed in proptest::collection::vec(0.0f64..10.0, 49)) {
            let cost: Vec<f64> = seed[..a * b].to_vec();
            let plan = uniform_transport(&cost, a, b);
            for i in 0..a {
                let row: f64 = plan.mass[i * b..(i + 1) * b].iter().sum();
                prop_assert!((row - 1.0 / a as f64).abs() < 1e-12);
            }
            for j in 0..b {
                let col: f64 = (0..a).map(|i| plan.mass[i * b + j]).sum();
                prop_assert!((col - 1.0 / b as f64).abs() < 1e-12);
            }
            if a == b {
                let best = assignment_cost(&cost, b, &hungarian(&cost, a, b)) / a as f64;
                prop_assert!((plan.cost - best).abs() < 1e-9);
            }
            // Replicating every source b times and every target a times gives an equal-size problem whose
            // best assignment / (a b) is the transport optimum.
            let n = a * b;
            let replicated: Vec<f64> = (0..n * n).map(|k| cost[(k / n / b) * b + (k % n) / a]).collect();
            let best = assignment_cost(&replicated, n, &hungarian(&replicated, n, n)) / n as f64;
            prop_assert!((plan.cost - best).abs() < 1e-9);
        }
    }

    #[test]
    fn solvers_survive_nan_costs() {
        let cost = [f64::NAN, 1.0, 2.0, f64::INFINITY];
        assert_eq!(hungarian(&cost, 2, 2), vec![Some(1), Some(0)]);
        let plan = uniform_transport(&cost, 2, 2);
        assert!((plan.mass.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
