//! `dcbf_core::scenario::parse_scenarios` on arbitrary bytes and on scenario-shaped JSON with
//! hostile numbers.
//!
//! Properties: it never panics; an `Ok` holds only finite numbers, speeds `v ≥ 0`, controls
//! inside their bounds, and for every obstacle a chain (`b`, `ψ1`, `ψ2` and the dCBF row) that is
//! finite and meets `b > 0`, `ψ1 ≥ 0`, `ψ2 ≥ 0` at `t = 0`; writing the scenarios back out with
//! `scenarios_to_json` and parsing them again gives the same scenarios.
#![no_main]

use arbitrary::{Result, Unstructured};
use dcbf_core::config::CaseStudy;
use dcbf_core::hocbf::{BicycleDisk, DcbfRow, RowSource};
use dcbf_core::scenario::{parse_scenarios, scenarios_to_json, Scenario};
use dcbf_fuzz::json_number;
use libfuzzer_sys::fuzz_target;

/// `"key": number` for an optional field (present two times in three).
fn field(u: &mut Unstructured<'_>, out: &mut Vec<String>, key: &str, scale: f64) -> Result<()> {
    if u.ratio(2u8, 3)? {
        out.push(format!("\"{key}\": {}", json_number(u, scale)?));
    }
    Ok(())
}

fn obstacle(u: &mut Unstructured<'_>) -> Result<String> {
    let mut f = Vec::new();
    field(u, &mut f, "x", 60.0)?;
    field(u, &mut f, "y", 5.0)?;
    field(u, &mut f, "v", 30.0)?;
    if u.ratio(1u8, 20)? {
        f.push("\"vy\": 1".to_owned());
    }
    Ok(format!("{{{}}}", f.join(", ")))
}

/// A scenario file with hostile numbers in valid places (and now and then a wrong key).
fn structured(u: &mut Unstructured<'_>) -> Result<String> {
    let n = u.int_in_range(0..=4)?;
    let mut entries = Vec::new();
    for _ in 0..n {
        let mut ego = Vec::new();
        for (key, scale) in [("px", 60.0), ("py", 5.0)] {
            if u.ratio(19u8, 20)? {
                ego.push(format!("\"{key}\": {}", json_number(u, scale)?));
            }
        }
        field(u, &mut ego, "theta", 1.0)?;
        field(u, &mut ego, "v", 30.0)?;
        field(u, &mut ego, "delta", 0.6)?;
        field(u, &mut ego, "a", 5.0)?;
        let mut e = vec![format!("\"ego\": {{{}}}", ego.join(", "))];
        if u.ratio(3u8, 4)? {
            e.push(format!("\"obstacle\": {}", obstacle(u)?));
        }
        if u.ratio(1u8, 2)? {
            let seed = if u.ratio(7u8, 8)? {
                u.arbitrary::<u64>()?.to_string()
            } else {
                json_number(u, 1e6)?
            };
            e.push(format!("\"seed\": {seed}"));
        }
        if u.ratio(1u8, 3)? {
            let k = u.int_in_range(0..=3)?;
            let extra = (0..k).map(|_| obstacle(u)).collect::<Result<Vec<_>>>()?;
            e.push(format!("\"extra_obstacles\": [{}]", extra.join(", ")));
        }
        if u.ratio(1u8, 30)? {
            e.push("\"unknown\": 0".to_owned());
        }
        entries.push(format!("{{{}}}", e.join(", ")));
    }
    Ok(format!("{{\"scenarios\": [{}]}}", entries.join(", ")))
}

fn check(cs: &CaseStudy, scenarios: &[Scenario]) {
    assert!(!scenarios.is_empty(), "Ok with no scenario");
    let mut row = DcbfRow::default();
    for (i, s) in scenarios.iter().enumerate() {
        let st = &s.start;
        let obstacles = s.obstacles();
        let numbers = st.x.iter().chain(&st.u).copied().chain(
            obstacles
                .iter()
                .flat_map(|o| [o.x0, o.y0, o.vx, o.vy, o.length, o.width]),
        );
        for v in numbers {
            assert!(
                v.is_finite(),
                "scenario {i}: non-finite number {v} in {s:?}"
            );
        }
        assert!(st.x[3] >= 0.0, "scenario {i}: negative speed");
        assert!(
            st.u[0].abs() <= cs.delta_max && st.u[1].abs() <= cs.accel_max,
            "scenario {i}: initial control outside its bounds"
        );
        for (j, o) in obstacles.iter().enumerate() {
            let rows = BicycleDisk::new(cs.bicycle(), vec![cs.disk(*o)]);
            rows.row(0, &cs.params(), &st.x, &st.u, 0.0, &mut row)
                .unwrap_or_else(|e| panic!("scenario {i} obstacle {j}: row failed: {e}"));
            let values = row.psi.iter().chain(&row.a).chain([&row.c]);
            for v in values {
                assert!(
                    v.is_finite(),
                    "scenario {i} obstacle {j}: non-finite chain value {v} in {row:?} for {s:?}"
                );
            }
            assert!(
                row.psi[0] > 0.0 && row.psi[1] >= 0.0 && row.psi[2] >= 0.0,
                "scenario {i} obstacle {j}: preconditions fail: {row:?}"
            );
        }
    }
    let text = scenarios_to_json(scenarios);
    let again = parse_scenarios(text.as_bytes(), cs)
        .unwrap_or_else(|e| panic!("written scenarios do not parse again: {e}\n{text}"));
    assert_eq!(again, scenarios, "round trip changed the scenarios");
}

fuzz_target!(|data: &[u8]| {
    let cs = CaseStudy::default();
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let text;
    let bytes = if mode % 2 == 0 {
        rest
    } else {
        let mut u = Unstructured::new(rest);
        let Ok(t) = structured(&mut u) else {
            return;
        };
        text = t;
        text.as_bytes()
    };
    let result = parse_scenarios(bytes, &cs);
    if dcbf_fuzz::verbose() {
        eprintln!("scenario_parser input: {}", String::from_utf8_lossy(bytes));
        eprintln!("scenario_parser: {:?}", result.as_ref().map(Vec::len));
    }
    if let Ok(scenarios) = result {
        check(&cs, &scenarios);
    }
});
