//! Feasibility by construction: backup manoeuvres whose certificate becomes rows of the QP.
//!
//! The dCBF rows alone can conflict with the control-bound rows (the paper's remark on
//! feasibility): from states with `b > 0, ψ1 ≥ 0, ψ2 ≥ 0` that are closing too fast, no `u̇`
//! inside the rate box keeps `ψ̇2 + ϑ ψ2 ≥ 0`. This module adds, for a *backup law* `B` (a
//! feedback `u̇_B(z)` that never leaves the box, [`backup`]), one certificate per safety item:
//! `h_q(z, t) = inf_{τ ≥ 0} [ρ_q(τ) − m_q(τ)]`, the margin by which the dCBF row of item `q`
//! holds along `B` run from `z` for ever ([`certificate`]). On the set where every `h_q ≥ 0`
//! (and the chains `ψ ≥ 0` hold):
//!
//! 1. `u̇_B(z)` satisfies every row of the QP: the bound rows (it is inside the box), the dCBF
//!    rows (`ψ(m+1)(ϑp) ≥ ψ(m+1)(ϑ_F) = ρ_q(0) ≥ m_q(0) > 0` for `ϑp ≥ ϑ_F`, since `ψm ≥ 0`),
//!    and the certificate's own rows `ḣ_q + α h_q ≥ 0` (along `B` each `h_q` grows: the future
//!    of `B` from `z(s)` is the future from `z` shifted by `s`, and the margin grows with `τ`);
//!    so **the QP is feasible**;
//! 2. the QP's solution satisfies the certificate's rows, so every `h_q` stays `≥ 0`: the set is
//!    forward invariant, the QP stays feasible for all time, and its dCBF rows keep the chains
//!    and `b` non-negative.
//!
//! The law is chosen at the start of each control period from a small library (the current one
//! is kept while its certificate is comfortable, and it is always a candidate, so the set stays
//! invariant across the switch). A start is in the guarantee's set when some law of the
//! library certifies it ([`Feasibility::certify`]).

pub mod backup;
pub mod certificate;
mod cheb;
pub mod dual;

pub use backup::{
    default_library, BackupLaw, BackupSpec, LawTuning, Rollout, RolloutPoint, Speed, Steer,
    NEAR_MARGIN,
};
pub use certificate::{
    item_scale, Boundary, Candidate, Certificate, CertificateTuning, Found, Gains, MINUS_INF,
};

use crate::filter::ControlBounds;
use crate::hocbf::Item;
use crate::obstacle::Obstacle;

/// The feasibility layer's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct FeasibilityConfig {
    /// The backup laws to choose from.
    pub library: Vec<BackupSpec>,
    /// How the laws use the box.
    pub laws: LawTuning,
    /// The certificate's gains and margins.
    pub certificate: CertificateTuning,
    /// The current law is kept at a period's start while its score (the smallest `h_q / S_q`)
    /// is at least this.
    pub keep_score: f64,
    /// After a search of the library kept the current law (no other was better), the next
    /// searches wait this many periods unless the current law's score falls below zero.
    pub search_pause: usize,
}

impl Default for FeasibilityConfig {
    fn default() -> Self {
        Self {
            library: default_library(),
            laws: LawTuning::default(),
            certificate: CertificateTuning::default(),
            keep_score: 0.02,
            search_pause: 5,
        }
    }
}

/// The outcome of certifying a state with the library.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    /// The index of the best law in the library.
    pub best: usize,
    /// Its name.
    pub name: &'static str,
    /// The law as resolved at this state (its targets fixed; see [`Speed::Near`]).
    pub law: Option<BackupLaw>,
    /// Its score: the smallest `h_q / S_q` over the items (`≥ 0`: certified).
    pub score: f64,
    /// The item with that smallest value.
    pub item: usize,
}

/// The law in force and the certificate's candidates found at the period's start.
#[derive(Clone, Debug)]
struct Selected {
    law: BackupLaw,
    index: usize,
    score: f64,
    /// Periods to wait before searching the library again.
    pause: usize,
    /// The scan that scored the law at the period's start, and where: the first right-hand
    /// side evaluation of a period is at that very state, so its rows reuse it.
    scan: Option<Scan>,
}

/// Each item's certificate minima for a law at `(x, u, t)`.
#[derive(Clone, Debug)]
struct Scan {
    at: ([f64; 4], [f64; 2], f64, Gains),
    found: Vec<Vec<Found>>,
}

/// The feasibility rows of a filter: the certificate of the law in force, per item.
#[derive(Clone, Debug)]
pub struct Feasibility {
    /// The settings.
    pub config: FeasibilityConfig,
    /// The safety items (as the filter's dCBF rows).
    pub items: Vec<Item>,
    /// The wheelbase `l`, m.
    pub wheelbase: f64,
    /// The control bounds the laws stay inside.
    pub bounds: ControlBounds,
    selected: Option<Selected>,
    found: Vec<Vec<Found>>,
    rows: Vec<([f64; 2], f64)>,
    /// Periods that started with no law certifying the state to within the rows' tolerance
    /// (`h ≥ −η S` for every item; the rows then only push back).
    pub uncertified_periods: usize,
    /// The lowest score of the law in force at a period's start so far (`+∞` before the first).
    pub lowest_score: f64,
}

impl Feasibility {
    /// Rows for `items` of the bicycle with wheelbase `wheelbase` inside `bounds`.
    pub fn new(
        config: FeasibilityConfig,
        items: Vec<Item>,
        wheelbase: f64,
        bounds: ControlBounds,
    ) -> Self {
        Self {
            config,
            items,
            wheelbase,
            bounds,
            selected: None,
            found: Vec::new(),
            rows: Vec::new(),
            uncertified_periods: 0,
            lowest_score: f64::INFINITY,
        }
    }

    fn certificate(&self, law: BackupLaw, gains: Gains) -> Certificate<'_> {
        Certificate {
            law,
            wheelbase: self.wheelbase,
            items: &self.items,
            gains,
            tuning: self.config.certificate,
        }
    }

    fn obstacles(&self) -> Vec<Obstacle> {
        let mut out: Vec<Obstacle> = Vec::new();
        for it in &self.items {
            if !out.contains(&it.obstacle) {
                out.push(it.obstacle);
            }
        }
        out
    }

    /// Scans `law` from `(x, u, t)`: the candidates of every item and the score.
    fn scan_law(
        &self,
        law: BackupLaw,
        gains: Gains,
        x: &[f64; 4],
        u: &[f64; 2],
        t: f64,
    ) -> (f64, usize, Vec<Vec<Found>>) {
        let cert = self.certificate(law, gains);
        let r = cert.rollout(x, u);
        let mut seeds = vec![Vec::new(); self.items.len()];
        cert.minima(&r, &self.items, t, &mut seeds);
        let (mut score, mut worst) = (f64::INFINITY, 0);
        for (q, (item, found)) in self.items.iter().zip(&seeds).enumerate() {
            let h = found.iter().map(|f| f.value).fold(f64::INFINITY, f64::min);
            let s = h / item_scale(item);
            if s < score {
                score = s;
                worst = q;
            }
        }
        (score, worst, seeds)
    }

    /// The best law of the library at `(x, u, t)`.
    pub fn certify(&self, x: &[f64; 4], u: &[f64; 2], t: f64, gains: Gains) -> Verdict {
        let obstacles = self.obstacles();
        let mut best = Verdict {
            best: 0,
            name: "",
            law: None,
            score: f64::NEG_INFINITY,
            item: 0,
        };
        for (i, spec) in self.config.library.iter().enumerate() {
            let law = spec.resolve(&self.config.laws, &self.bounds, x[3], *u, &obstacles);
            let (score, item, _) = self.scan_law(law, gains, x, u, t);
            if score > best.score {
                best = Verdict {
                    best: i,
                    name: spec.name,
                    law: Some(law),
                    score,
                    item,
                };
            }
        }
        best
    }

    /// Chooses the law for the period starting at `(x, u, t)`: the current one while its
    /// score is at least `keep_score` (and, for a law with a steering transient, while no
    /// transient-free law is as comfortable: those are the cheapest to certify), else the best of
    /// the library and the current one.
    pub fn begin_period(&mut self, x: &[f64; 4], u: &[f64; 2], t: f64, gains: Gains) {
        let keep = self.config.keep_score;
        let select = |law: BackupLaw, index: usize, pause: usize, me: &Self| {
            let (score, _, found) = me.scan_law(law, gains, x, u, t);
            Selected {
                law,
                index,
                score,
                pause,
                scan: Some(Scan {
                    at: (*x, *u, t, gains),
                    found,
                }),
            }
        };
        let better =
            |a: &Option<Selected>, b: &Selected| a.as_ref().is_none_or(|a| b.score > a.score);
        let previous = self.selected.take();
        let mut current = previous.map(|cur| select(cur.law, cur.index, cur.pause, self));
        // Kept without a search while comfortable (a transient-free law), or while certified and
        // a search found nothing better lately.
        let tolerance = self.config.certificate.tolerance;
        if let Some(mut cur) = current.take_if(|cur| {
            let paused = cur.pause > 0 && cur.score >= -tolerance;
            (cur.score >= keep && cur.law.transient_free()) || paused
        }) {
            cur.pause = cur.pause.saturating_sub(1);
            self.lowest_score = self.lowest_score.min(cur.score);
            self.selected = Some(cur);
            return;
        }
        let current_index = current.as_ref().map(|c| c.index);
        let obstacles = self.obstacles();
        let (mut best, mut cheap): (Option<Selected>, Option<Selected>) = (None, None);
        for (i, spec) in self.config.library.iter().enumerate() {
            let law = spec.resolve(&self.config.laws, &self.bounds, x[3], *u, &obstacles);
            let s = select(law, i, 0, self);
            if law.transient_free() && better(&cheap, &s) {
                cheap = Some(s.clone());
            }
            if better(&best, &s) {
                best = Some(s);
            }
        }
        if let Some(cur) = current {
            if better(&best, &cur) || cur.score >= keep {
                best = Some(cur);
            }
        }
        // The cheapest to certify when it is comfortable.
        if cheap.as_ref().is_some_and(|c| c.score >= keep) {
            best = cheap;
        }
        if let Some(b) = best.as_mut() {
            // The rows keep the certificate above −η (see `CertificateTuning::tolerance`).
            self.lowest_score = self.lowest_score.min(b.score);
            if b.score < -self.config.certificate.tolerance {
                self.uncertified_periods += 1;
            }
            // Nothing better than the law in force: look again only in a while.
            b.pause = if Some(b.index) == current_index {
                self.config.search_pause
            } else {
                0
            };
        }
        self.selected = best;
    }

    /// Forgets the law in force (after a change of the scene): the next period chooses afresh.
    pub fn reset(&mut self) {
        self.selected = None;
    }

    /// The law in force and its library index, if a period has begun.
    pub fn law(&self) -> Option<(usize, &BackupLaw)> {
        self.selected.as_ref().map(|s| (s.index, &s.law))
    }

    /// The score of the law in force at the period's start.
    pub fn score(&self) -> Option<f64> {
        self.selected.as_ref().map(|s| s.score)
    }

    /// Appends the certificate's rows at `(x, u, t)` in the form `G ŷ ≤ h` (`−a · ŷ ≤ c`), one
    /// per local minimum of each item's certificate (found afresh at this state); returns how
    /// many. Nothing before the first [`Self::begin_period`].
    pub fn append_rows(
        &mut self,
        x: &[f64; 4],
        u: &[f64; 2],
        xdot: &[f64; 4],
        t: f64,
        gains: Gains,
        g: &mut Vec<f64>,
        h: &mut Vec<f64>,
    ) -> usize {
        let Some(selected) = self.selected.as_mut() else {
            return 0;
        };
        let law = selected.law;
        // At the state the period began from, the scan that chose the law is this state's.
        let scanned = selected
            .scan
            .take()
            .filter(|s| s.at == (*x, *u, t, gains))
            .map(|s| s.found);
        let mut found = std::mem::take(&mut self.found);
        let mut rows = std::mem::take(&mut self.rows);
        let cert = self.certificate(law, gains);
        match scanned {
            Some(scan) => found = scan,
            None => {
                let r = cert.rollout(x, u);
                found.resize(self.items.len(), Vec::new());
                cert.minima(&r, &self.items, t, &mut found);
            }
        }
        rows.clear();
        cert.rows_items(&self.items, x, u, xdot, t, &found, &mut rows);
        for &(a, c) in &rows {
            g.extend([-a[0], -a[1]]);
            h.push(c);
        }
        let n = rows.len();
        self.found = found;
        self.rows = rows;
        n
    }
}
