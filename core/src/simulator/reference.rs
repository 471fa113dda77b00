//! Where `y` comes from in an episode: the references a [`ReferenceSpec`] names, dispatched.

use super::*;

/// A trained policy as a reference: the LiDAR block of its input is held over the period.
#[derive(Clone, Debug)]
pub(super) struct PolicyReference {
    pub(super) policy: Box<Policy>,
    pub(super) theta_p: Option<f64>,
    /// A `ϑp` that replaces the head's (see [`Simulation::set_theta_p`]).
    pub(super) fixed_theta_p: Option<f64>,
    pub(super) error: Option<PolicyError>,
}

/// The NMPC expert as a reference: at each period's start it solves from the state and control
/// there, and `y` is the rate that takes the control to the expert's by the period's end
/// (`(u* − u) / dt`, held over the period). Unfiltered (`u̇ = y`), that is the expert with its
/// control ramped over each period instead of jumped; through the dCBF filter it is the expert
/// kept inside the filter's guarantee.
#[derive(Debug)]
pub(super) struct ExpertReference {
    nmpc: Nmpc,
    obstacles: Vec<Obstacle>,
    dt: f64,
    y: [f64; 2],
    pub(super) error: Option<NmpcError>,
}

impl ExpertReference {
    fn begin_period(&mut self, t: f64, x: &[f64], u: &[f64]) {
        let (x4, u2) = ([x[0], x[1], x[2], x[3]], [u[0], u[1]]);
        match self.nmpc.solve(x4, u2, &self.obstacles, t) {
            Ok(step) => {
                self.y = std::array::from_fn(|m| (step.u[m] - u2[m]) / self.dt);
            }
            Err(e) => {
                self.error.get_or_insert(e);
                self.y = [f64::NAN; 2];
            }
        }
    }
}

#[derive(Debug)]
pub(super) enum SimReference {
    Policy(PolicyReference),
    Expert(Box<ExpertReference>),
    Adversarial(AdversarialReference),
    Random(Box<RandomReference>),
    Saturating(SaturatingReference),
    Zero(ZeroReference),
    Driver(DriverReference),
}

impl Reference for SimReference {
    fn begin_period(&mut self, t: f64, x: &[f64], u: &[f64]) {
        match self {
            Self::Policy(_) => {}
            Self::Expert(r) => r.begin_period(t, x, u),
            Self::Adversarial(r) => r.begin_period(t, x, u),
            Self::Random(r) => r.begin_period(t, x, u),
            Self::Saturating(r) => r.begin_period(t, x, u),
            Self::Zero(r) => r.begin_period(t, x, u),
            Self::Driver(r) => r.begin_period(t, x, u),
        }
    }

    fn y(&mut self, t: f64, x: &[f64], u: &[f64], out: &mut [f64]) {
        match self {
            Self::Policy(p) => {
                let observation = p.policy.config().observation;
                let rest = observation.inputs(x, u);
                match p
                    .policy
                    .forward_with_prefix(&rest[..observation.state_dim()])
                {
                    Ok(o) => {
                        out[0] = f64::from(o.y[0]);
                        out[1] = f64::from(o.y[1]);
                        p.theta_p = Some(f64::from(o.theta_p));
                    }
                    Err(e) => {
                        p.error.get_or_insert(e);
                        out.fill(f64::NAN);
                    }
                }
            }
            Self::Expert(r) => out.copy_from_slice(&r.y),
            Self::Adversarial(r) => r.y(t, x, u, out),
            Self::Random(r) => r.y(t, x, u, out),
            Self::Saturating(r) => r.y(t, x, u, out),
            Self::Zero(r) => r.y(t, x, u, out),
            Self::Driver(r) => r.y(t, x, u, out),
        }
    }

    fn theta_p(&self) -> Option<f64> {
        match self {
            Self::Policy(p) => p.fixed_theta_p.or(p.theta_p),
            _ => None,
        }
    }
}

/// Offsets the reference's stream from the noise's, so both come from the scenario's one seed.
const REFERENCE_STREAM: u64 = 0x9E37_79B9_7F4A_7C15;

impl SimReference {
    /// The reference `spec` names, for an episode of `cfg` from `scenario`; a policy sets the
    /// filter's class-K gains to its own.
    pub(super) fn new(
        spec: ReferenceSpec,
        cfg: &SimConfig,
        scenario: &Scenario,
        filter: &mut DcbfFilter<BicycleItems>,
    ) -> Result<Self, SimError> {
        let cs = &cfg.case;
        Ok(match spec {
            ReferenceSpec::Policy(policy) => {
                let observation = policy.config().observation;
                let want = cfg.lidar.rays + observation.state_dim();
                if policy.input_dim() != want {
                    return Err(SimError::Config(format!(
                        "the policy takes {} inputs but the LiDAR gives {} rays + {} state inputs \
                         (observation {}) = {want}",
                        policy.input_dim(),
                        cfg.lidar.rays,
                        observation.state_dim(),
                        observation.name()
                    )));
                }
                filter.params.p = policy.config().gains.p.to_vec();
                SimReference::Policy(PolicyReference {
                    policy,
                    theta_p: None,
                    fixed_theta_p: None,
                    error: None,
                })
            }
            spec => Self::built_in(spec, cs, scenario)?,
        })
    }

    /// Every reference but a policy: they need nothing but the case and the scenario.
    fn built_in(
        spec: ReferenceSpec,
        cs: &CaseStudy,
        scenario: &Scenario,
    ) -> Result<Self, SimError> {
        let authority = [cs.delta_max, cs.accel_max];
        Ok(match spec {
            ReferenceSpec::Policy(_) => {
                return Err(SimError::Config(
                    "a policy reads the LiDAR, which only a Simulation casts".into(),
                ))
            }
            ReferenceSpec::Adversarial => Self::Adversarial(AdversarialReference::new(
                scenario.start.obstacle,
                authority,
            )),
            ReferenceSpec::Random => Self::Random(Box::new(RandomReference::new(
                scenario.seed ^ REFERENCE_STREAM,
                vec![2.0, 10.0],
            ))),
            ReferenceSpec::Saturating(side) => {
                Self::Saturating(SaturatingReference::new(side, authority))
            }
            ReferenceSpec::Zero => Self::Zero(ZeroReference),
            ReferenceSpec::Expert => Self::Expert(Box::new(ExpertReference {
                nmpc: Nmpc::new(NmpcConfig::default(), cs.clone())?,
                obstacles: scenario.obstacles(),
                dt: cs.dt,
                y: [0.0; 2],
                error: None,
            })),
            ReferenceSpec::Driver => Self::Driver(DriverReference::default()),
            ReferenceSpec::Held => Self::Driver(DriverReference {
                centring: 0.0,
                ..DriverReference::default()
            }),
        })
    }
}

impl ReferenceSpec {
    /// The reference this spec names for an episode from `scenario`, as a [`Simulation`] would
    /// build it (the random reference draws from the scenario's seed, in its own stream), for a
    /// caller that steps the loop itself (e.g. with [`run_episode`](crate::closed_loop::run_episode)).
    /// A policy is an error: its LiDAR input is the simulator's to cast.
    pub fn build(self, cs: &CaseStudy, scenario: &Scenario) -> Result<impl Reference, SimError> {
        SimReference::built_in(self, cs, scenario)
    }
}
