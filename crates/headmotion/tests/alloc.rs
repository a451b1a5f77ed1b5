//! After construction, stepping a crowd allocates nothing (counted by a wrapping global allocator, per
//! thread: the test harness's own threads allocate at any time, e.g. for its slow-test notices).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Arc;

use headmotion::landmarks::template_face;
use headmotion::{CharacterSpec, Crowd, Face, Model, ModelConfig, ModelKind, StateKind};

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}

fn allocs() -> usize {
    ALLOCS.with(|c| c.get())
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn stepping_allocates_nothing() {
    for (kind, state, slow) in [
        (ModelKind::Rnn, StateKind::Landmarks, false),
        (ModelKind::Transformer, StateKind::Landmarks, false),
        (ModelKind::Rnn, StateKind::Semantic { modes: 24 }, false),
        (
            ModelKind::Transformer,
            StateKind::Semantic { modes: 24 },
            false,
        ),
        // a slow layer (SPEC 9.8) and an activity envelope (SPEC 9.9) step in their preallocated
        // state too (a knot every 2 frames)
        (ModelKind::Rnn, StateKind::Semantic { modes: 24 }, true),
    ] {
        let mut cfg = ModelConfig::cpu(kind).with_state(state);
        if let ModelConfig::Transformer(t) = &mut cfg {
            t.context = 6;
        }
        let mut model = Model::random(cfg, 1).unwrap();
        if slow {
            let layer = headmotion::SlowWeights::random(3, 8, 1);
            let config = headmotion::SlowConfig { hold: 2, gain: 1.0 };
            model = model.with_slow_layer(Some(layer), config).unwrap();
            let act = headmotion::ActivityConfig {
                between: 0.5,
                within: 0.7,
                tau: 0.3,
            };
            model = model.with_activity(act).unwrap();
        }
        let model = Arc::new(model);
        let face = Face::normalised(&template_face()).unwrap();
        let mut crowd = Crowd::new(
            model,
            (0..5)
                .map(|s| CharacterSpec::new(face.clone(), s))
                .collect(),
        )
        .unwrap();
        crowd.step();
        let before = allocs();
        for _ in 0..20 {
            crowd.step();
        }
        crowd.reset(2, 9).unwrap();
        crowd.step();
        let after = allocs();
        assert_eq!(
            after - before,
            0,
            "{kind:?} {state:?} slow {slow}: {} allocations while stepping",
            after - before
        );
    }
}
