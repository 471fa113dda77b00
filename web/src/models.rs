//! `Models`: the two trained policies of the demo, read once from their files' bytes.

use crate::args::js;
use dcbf_core::policy::{Kernel, Kind, Policy, PolicyError};
use wasm_bindgen::prelude::*;

/// The neural ODE and the dCBF policy, each from its `model.json` and `model.safetensors`
/// (the trainer's file contract, checked by `dcbf-core`).
#[wasm_bindgen]
#[derive(Clone, Debug)]
pub struct Models {
    pub(crate) node: Policy,
    pub(crate) dcbf: Policy,
}

#[wasm_bindgen]
impl Models {
    /// Reads both models; a file that is not a model of the expected kind is an error that
    /// names it.
    #[wasm_bindgen(constructor)]
    pub fn new(
        node_json: &[u8],
        node_safetensors: &[u8],
        dcbf_json: &[u8],
        dcbf_safetensors: &[u8],
    ) -> Result<Models, JsError> {
        let load = |name: &str, json: &[u8], weights: &[u8], kind: Kind| {
            let policy =
                Policy::from_bytes(json, weights).map_err(|e| js(format!("{name} model: {e}")))?;
            if policy.config().kind != kind {
                return Err(js(format!(
                    "{name} model: its model.json says kind {:?}, expected {kind:?}",
                    policy.config().kind
                )));
            }
            Ok(policy)
        };
        Ok(Self {
            node: load("neural ODE", node_json, node_safetensors, Kind::Node)?,
            dcbf: load("dCBF", dcbf_json, dcbf_safetensors, Kind::Dcbf)?,
        })
    }
}

impl Models {
    /// Both policies evaluate with `kernel` from now on (outputs bit-identical, speed only;
    /// natively, to time the page's work on the lanes wasm has). A kernel this CPU lacks is an
    /// error and changes nothing.
    pub fn set_kernel(&mut self, kernel: Kernel) -> Result<(), PolicyError> {
        // Whether a kernel runs depends on the CPU alone: if the first policy takes it, so does
        // the second, and a refusal leaves both as they were.
        self.node.set_kernel(kernel)?;
        self.dcbf.set_kernel(kernel)
    }
}
