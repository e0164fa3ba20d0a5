//! The message structs generated at build time by `dbc-codegen` from `can-dbc/finforce.dbc`
//! (`build.rs`): bit packing, scaling and range-checked setters. Nothing else in the crate packs
//! a frame; [`super::codec`] turns these into SI quantities.
#![allow(clippy::all, clippy::pedantic, missing_docs, unused_comparisons)]

include!(concat!(env!("OUT_DIR"), "/messages.rs"));
