//! Progress display and quiet handling of panics inside third-party decoders.

use indicatif::{ProgressBar, ProgressStyle};
use std::cell::Cell;
use std::sync::Once;

/// A bar with position, rate and ETA; `unit` names what is counted.
pub fn bar(len: u64, unit: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let template =
        format!("{{msg}} [{{bar:30}}] {{pos}}/{{len}} {unit} ({{per_sec}}, ETA {{eta}})");
    pb.set_style(
        ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

thread_local! {
    static QUIET: Cell<bool> = const { Cell::new(false) };
}
static HOOK: Once = Once::new();

/// Run `f` with the panic message suppressed on this thread: the caller turns the panic into an
/// error of its own that names the file.
pub fn quiet_panics<T>(f: impl FnOnce() -> T) -> T {
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(Cell::get) {
                default(info);
            }
        }));
    });
    let before = QUIET.with(|q| q.replace(true));
    let out = f();
    QUIET.with(|q| q.set(before));
    out
}
