//! The built-in body model, generated deterministically in code (to be written).

use crate::body_model::BodyModel;

impl BodyModel {
    /// The built-in body model (placeholder until the generator lands).
    pub fn builtin() -> Self {
        unimplemented!("built-in model generator not written yet")
    }
}
