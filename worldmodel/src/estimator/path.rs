//! Shortest paths between frames over a view's edges (bidirectional breadth-first search).

use std::collections::HashMap;

use super::Step;
use crate::FrameId;

/// A hash map keyed by frames (or frame states, estimate ids, names of frames and sensors):
/// a multiplicative hash, since the keys are chosen by the model, not by an adversary
/// (SipHash dominated the searches). Nothing iterates such a map where the order shows.
pub(crate) type FrameMap<K, V> = HashMap<K, V, std::hash::BuildHasherDefault<IdHasher>>;

/// A multiplicative hasher for small integer keys.
#[derive(Default)]
pub(crate) struct IdHasher(u64);

impl std::hash::Hasher for IdHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    /// Eight bytes at a time (a name: a sensor's or a frame's, looked up on every sample
    /// and query by name), the tail zero-padded.
    fn write(&mut self, bytes: &[u8]) {
        let mut chunks = bytes.chunks_exact(8);
        for chunk in &mut chunks {
            let mut word = [0u8; 8];
            word.copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(word));
        }
        let tail = chunks.remainder();
        if !tail.is_empty() {
            let mut word = [0u8; 8];
            word[..tail.len()].copy_from_slice(tail);
            self.write_u64(u64::from_le_bytes(word));
        }
    }

    fn write_u8(&mut self, i: u8) {
        self.write_u64(u64::from(i));
    }

    fn write_u32(&mut self, i: u32) {
        self.write_u64(u64::from(i));
    }

    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }

    fn write_usize(&mut self, i: usize) {
        self.write_u64(i as u64);
    }
}

/// One edge as seen from a frame: the step, the frame at its other end, and whether
/// following it from this frame goes along its direction (`from → to`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Hop {
    pub step: Step,
    pub other: FrameId,
    pub forward: bool,
}

/// Frames reached by one side of the search, with the hop that reached each: a short list
/// while small (pose queries through a few frames stay allocation-light), a map beyond.
#[derive(Default)]
struct Visited {
    small: Vec<(FrameId, Option<(FrameId, Hop)>)>,
    large: FrameMap<FrameId, Option<(FrameId, Hop)>>,
}

impl Visited {
    const SMALL: usize = 32;

    fn new(start: FrameId) -> Self {
        let mut v = Self::default();
        v.small.push((start, None));
        v
    }

    fn get(&self, frame: &FrameId) -> Option<&Option<(FrameId, Hop)>> {
        if self.large.is_empty() {
            self.small.iter().find(|(f, _)| f == frame).map(|(_, h)| h)
        } else {
            self.large.get(frame)
        }
    }

    fn contains_key(&self, frame: &FrameId) -> bool {
        self.get(frame).is_some()
    }

    fn insert(&mut self, frame: FrameId, hop: Option<(FrameId, Hop)>) {
        if self.large.is_empty() && self.small.len() < Self::SMALL {
            self.small.push((frame, hop));
            return;
        }
        if self.large.is_empty() {
            self.large.extend(self.small.drain(..));
        }
        self.large.insert(frame, hop);
    }
}

/// The fewest-hop path `a → b`, as `(step, forward)` pairs, over the edges `neighbours`
/// lists. Stops as soon as either side runs out of frames, so a search from a frame in a
/// small component costs only that component.
pub(crate) fn shortest_path(
    a: FrameId,
    b: FrameId,
    mut neighbours: impl FnMut(FrameId, &mut Vec<Hop>),
) -> Option<Vec<(Step, bool)>> {
    if a == b {
        return Some(Vec::new());
    }
    // For each visited frame: the hop that reached it, as seen from the frame it came from.
    let mut from_a = Visited::new(a);
    let mut from_b = Visited::new(b);
    let mut frontier_a = vec![a];
    let mut frontier_b = vec![b];
    let mut hops = Vec::new();
    // A frame without any edge ends the search at once.
    for end in [a, b] {
        hops.clear();
        neighbours(end, &mut hops);
        if hops.is_empty() {
            return None;
        }
    }
    while !frontier_a.is_empty() && !frontier_b.is_empty() {
        let expand_a = frontier_a.len() <= frontier_b.len();
        let (frontier, seen, other_seen) = if expand_a {
            (&mut frontier_a, &mut from_a, &from_b)
        } else {
            (&mut frontier_b, &mut from_b, &from_a)
        };
        let mut next = Vec::new();
        let mut meet = None;
        'level: for &frame in frontier.iter() {
            hops.clear();
            neighbours(frame, &mut hops);
            for hop in &hops {
                if seen.contains_key(&hop.other) {
                    continue;
                }
                seen.insert(hop.other, Some((frame, *hop)));
                if other_seen.contains_key(&hop.other) {
                    meet = Some(hop.other);
                    break 'level;
                }
                next.push(hop.other);
            }
        }
        if let Some(middle) = meet {
            return Some(join(middle, &from_a, &from_b));
        }
        *frontier = next;
    }
    None
}

/// The fewest-hop *simple* path `a → b` (no frame twice) holding at least one step for which
/// `counts` is true (Algorithm 1, line 10: a gseq not made of estimates alone).
///
/// A breadth-first search over (frame, counted yet) states finds the fewest-hop such walk;
/// when that walk repeats a frame (it would not be a cycle), an iterative-deepening search
/// over simple paths takes over, bounded below by the walk distances to `b`, so it finds the
/// fewest-hop simple path whenever one exists (within [`SIMPLE_PATH_BUDGET`] expansions).
pub(crate) fn shortest_path_through(
    a: FrameId,
    b: FrameId,
    mut neighbours: impl FnMut(FrameId, &mut Vec<Hop>),
    counts: impl Fn(&Step) -> bool,
) -> Option<Vec<(Step, bool)>> {
    if a == b {
        return None;
    }
    type State = (FrameId, bool);
    let mut parent: FrameMap<State, Option<(State, Hop)>> = FrameMap::default();
    parent.insert((a, false), None);
    let mut queue = std::collections::VecDeque::from([(a, false)]);
    let mut hops = Vec::new();
    let mut walk_repeats = false;
    'search: while let Some(state) = queue.pop_front() {
        let (frame, counted) = state;
        hops.clear();
        neighbours(frame, &mut hops);
        for hop in &hops {
            let next = (hop.other, counted || counts(&hop.step));
            if hop.other == a || (hop.other == b && !next.1) || parent.contains_key(&next) {
                continue;
            }
            parent.insert(next, Some((state, *hop)));
            if next == (b, true) {
                let mut steps = Vec::new();
                let mut frames = vec![b];
                let mut s = next;
                while let Some(Some((prev, hop))) = parent.get(&s) {
                    steps.push((hop.step, hop.forward));
                    if frames.contains(&prev.0) {
                        walk_repeats = true;
                        break 'search;
                    }
                    frames.push(prev.0);
                    s = *prev;
                }
                steps.reverse();
                return Some(steps);
            }
            if hop.other != b {
                queue.push_back(next);
            }
        }
    }
    if !walk_repeats {
        return None;
    }
    shortest_simple_path_through(a, b, neighbours, counts)
}

/// How many frames the iterative-deepening search of [`shortest_path_through`] may expand
/// before it gives up (deterministic: the same graph gives the same answer).
pub(crate) const SIMPLE_PATH_BUDGET: usize = 200_000;

/// The fewest-hop simple path `a → b` with a counted step, by iterative deepening with the
/// walk distances to `b` as lower bounds (IDA*). Ties go to the first path in hop order.
fn shortest_simple_path_through(
    a: FrameId,
    b: FrameId,
    mut neighbours: impl FnMut(FrameId, &mut Vec<Hop>),
    counts: impl Fn(&Step) -> bool,
) -> Option<Vec<(Step, bool)>> {
    // The edges of every frame reachable from `b` (edges are listed at both ends).
    let mut adjacency: HashMap<FrameId, Vec<Hop>> = HashMap::new();
    let mut order = std::collections::VecDeque::from([b]);
    while let Some(f) = order.pop_front() {
        if adjacency.contains_key(&f) {
            continue;
        }
        let mut out = Vec::new();
        neighbours(f, &mut out);
        for hop in &out {
            if !adjacency.contains_key(&hop.other) {
                order.push_back(hop.other);
            }
        }
        adjacency.insert(f, out);
    }
    if !adjacency.contains_key(&a) {
        return None;
    }
    // Walk distances to `b`: `to_b[(f, has)]`, the fewest hops of a walk `f → b` whose steps
    // hold a counted one (`has`) or not.
    let mut to_b: HashMap<(FrameId, bool), usize> = HashMap::from([((b, false), 0)]);
    let mut queue = std::collections::VecDeque::from([(b, false)]);
    while let Some((g, has)) = queue.pop_front() {
        let d = to_b.get(&(g, has)).copied().unwrap_or(0);
        for hop in adjacency.get(&g).into_iter().flatten() {
            let state = (hop.other, has || counts(&hop.step));
            if let std::collections::hash_map::Entry::Vacant(slot) = to_b.entry(state) {
                slot.insert(d + 1);
                queue.push_back(state);
            }
        }
    }
    let bound = |f: FrameId, counted: bool| -> Option<usize> {
        let with = to_b.get(&(f, true)).copied();
        if counted {
            match (with, to_b.get(&(f, false)).copied()) {
                (Some(x), Some(y)) => Some(x.min(y)),
                (x, y) => x.or(y),
            }
        } else {
            with
        }
    };
    let first = bound(a, false)?;
    struct Search<'a, C> {
        adjacency: &'a HashMap<FrameId, Vec<Hop>>,
        counts: C,
        a: FrameId,
        b: FrameId,
        limit: usize,
        budget: usize,
        frames: Vec<FrameId>,
        steps: Vec<(Step, bool)>,
    }
    fn dfs<C: Fn(&Step) -> bool>(
        s: &mut Search<'_, C>,
        bound: &dyn Fn(FrameId, bool) -> Option<usize>,
        frame: FrameId,
        counted: bool,
    ) -> bool {
        if s.budget == 0 {
            return false;
        }
        s.budget -= 1;
        let depth = s.steps.len();
        let adjacency = s.adjacency;
        for hop in adjacency.get(&frame).into_iter().flatten() {
            let next = counted || (s.counts)(&hop.step);
            if hop.other == s.a || s.frames.contains(&hop.other) {
                continue;
            }
            if hop.other == s.b {
                if next && depth + 1 == s.limit {
                    s.steps.push((hop.step, hop.forward));
                    return true;
                }
                continue;
            }
            if bound(hop.other, next).is_none_or(|h| depth + 1 + h > s.limit) {
                continue;
            }
            s.frames.push(hop.other);
            s.steps.push((hop.step, hop.forward));
            if dfs(s, bound, hop.other, next) {
                return true;
            }
            s.frames.pop();
            s.steps.pop();
        }
        false
    }
    let mut search = Search {
        adjacency: &adjacency,
        counts,
        a,
        b,
        limit: first,
        budget: SIMPLE_PATH_BUDGET,
        frames: vec![a],
        steps: Vec::new(),
    };
    while search.limit < adjacency.len() && search.budget > 0 {
        if dfs(&mut search, &bound, a, false) {
            return Some(search.steps);
        }
        search.limit += 1;
    }
    None
}

fn join(middle: FrameId, from_a: &Visited, from_b: &Visited) -> Vec<(Step, bool)> {
    let mut first = Vec::new();
    let mut cur = middle;
    while let Some(Some((prev, hop))) = from_a.get(&cur) {
        first.push((hop.step, hop.forward));
        cur = *prev;
    }
    first.reverse();
    let mut cur = middle;
    while let Some(Some((prev, hop))) = from_b.get(&cur) {
        // The hop went prev → cur on b's side; a's path goes cur → prev: reversed.
        first.push((hop.step, !hop.forward));
        cur = *prev;
    }
    first
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chain 0 - 1 - ... - n-1 of fixed steps, forward from lower to higher index.
    fn chain(n: u32) -> impl FnMut(FrameId, &mut Vec<Hop>) {
        move |f: FrameId, out: &mut Vec<Hop>| {
            if f.0 >= n {
                return;
            }
            let step = |i: u32| Step::Fixed(crate::RelationId(i));
            if f.0 > 0 {
                out.push(Hop {
                    step: step(f.0 - 1),
                    other: FrameId(f.0 - 1),
                    forward: false,
                });
            }
            if f.0 + 1 < n {
                out.push(Hop {
                    step: step(f.0),
                    other: FrameId(f.0 + 1),
                    forward: true,
                });
            }
        }
    }

    #[test]
    fn long_chains_switch_to_the_map_and_keep_the_order() {
        // 100 frames: more than Visited::SMALL on each side.
        let path = shortest_path(FrameId(0), FrameId(99), chain(100)).unwrap_or_default();
        assert_eq!(path.len(), 99);
        for (i, (step, forward)) in path.iter().enumerate() {
            assert_eq!(*step, Step::Fixed(crate::RelationId(i as u32)));
            assert!(*forward);
        }
        let back = shortest_path(FrameId(99), FrameId(3), chain(100)).unwrap_or_default();
        assert_eq!(back.len(), 96);
        assert!(back.iter().all(|(_, forward)| !*forward));
        assert!(shortest_path(FrameId(0), FrameId(150), chain(100)).is_none());
    }

    #[test]
    fn a_walk_that_repeats_a_frame_gives_way_to_the_shortest_simple_path() {
        // Estimates 0-1, 1-3, 5-3; Fixed Positions 1-2, 2-4, 4-5. The fewest-hop walk 0 → 3
        // with a Fixed Position is 0-1-2-1-3 (4 hops, frame 1 twice); the shortest simple
        // one is 0-1-2-4-5-3 (5 hops).
        let e = |i: u32| Step::Estimate(crate::EstimateId(i));
        let f = |i: u32| Step::Fixed(crate::RelationId(i));
        let edges = [
            (0, 1, e(0)),
            (1, 3, e(1)),
            (5, 3, e(2)),
            (1, 2, f(0)),
            (2, 4, f(1)),
            (4, 5, f(2)),
        ];
        let neighbours = |frame: FrameId, out: &mut Vec<Hop>| {
            for &(x, y, step) in &edges {
                if frame.0 == x {
                    out.push(Hop {
                        step,
                        other: FrameId(y),
                        forward: true,
                    });
                } else if frame.0 == y {
                    out.push(Hop {
                        step,
                        other: FrameId(x),
                        forward: false,
                    });
                }
            }
        };
        let counts = |s: &Step| !matches!(s, Step::Estimate(_));
        let path =
            shortest_path_through(FrameId(0), FrameId(3), neighbours, counts).unwrap_or_default();
        let steps: Vec<Step> = path.iter().map(|(s, _)| *s).collect();
        assert_eq!(steps, vec![e(0), f(0), f(1), f(2), e(2)]);
        assert_eq!(
            path.iter().map(|(_, fw)| *fw).collect::<Vec<_>>(),
            vec![true, true, true, true, true]
        );
    }
}
