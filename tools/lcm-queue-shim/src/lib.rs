//! `liblcm_queue_shim.so`: an `LD_PRELOAD` shim that gives every LCM subscription of a process a
//! large receive queue.
//!
//! Why it exists: `cdsp lab` records the session with Debian's `lcm-logger` (LCM 1.3.1, linked
//! dynamically against `liblcm.so.1`). `lcm-logger` subscribes with `lcm_subscribe` and never
//! calls `lcm_subscription_set_queue_capacity`, so its subscription keeps LCM's default capacity
//! of 30 messages. LCM's receive thread drops a message when every matching subscription already
//! has that many waiting for `lcm_handle`, so whenever `lcm-logger`'s main thread is descheduled
//! for a few milliseconds on a busy 2-core host it loses messages (we saw 5–40 of ~4,000 in a
//! lab session, even at nice −15), and two runs of the same seed wrote different logs.
//! `lcm-logger` 1.3.1 has no option for the queue capacity.
//!
//! What it does: it defines `lcm_subscribe`. Preloaded, that definition comes before liblcm's, so
//! the program's calls land here; the shim looks up the real `lcm_subscribe` and
//! `lcm_subscription_set_queue_capacity` in the next object (`dlsym(RTLD_NEXT, ..)`, i.e.
//! liblcm), subscribes, and sets the new subscription's capacity. The queue then only grows with
//! what the handler has not yet taken, so memory is spent only while the program lags. The shim
//! does not link liblcm itself, so preloading it into a program without LCM (e.g. `nice`, which
//! then execs `lcm-logger` with the same environment) does nothing.
//!
//! Usage:
//!
//! ```sh
//! cargo build --release -p lcm-queue-shim        # -> target/release/liblcm_queue_shim.so
//! LD_PRELOAD=$PWD/target/release/liblcm_queue_shim.so lcm-logger -f -q session.lcmlog
//! ```
//!
//! `cdsp lab` and the workspace tests start `lcm-logger` this way (`nodes::lcm::logger_command`).
//!
//! Environment:
//! - `CDSP_LCM_QUEUE_CAPACITY`: messages per subscription (default 1<<20 = 1,048,576). `0` is
//!   LCM's "no limit"; a value that is not an integer in `0..=i32::MAX` is reported on stderr and
//!   the default is used.
//! - `CDSP_LCM_QUEUE_SHIM_VERBOSE=1`: print one line on stderr per subscription (channel and
//!   capacity), e.g. to check that the shim is loaded.
//!
//! Errors never unwind into C: if a symbol cannot be found (the process has no liblcm, or an LCM
//! without `lcm_subscription_set_queue_capacity`), the shim says so on stderr and returns NULL
//! from `lcm_subscribe`, LCM's own failure value, rather than silently subscribing with the
//! 30-message queue.

use std::ffi::{c_char, c_int, c_void, CStr};
use std::io::Write as _;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::OnceLock;

/// Default capacity: far more than a lab session can queue while the logger is descheduled.
pub const DEFAULT_CAPACITY: c_int = 1 << 20;

/// LCM's `lcm_msg_handler_t`, passed through untouched.
pub type LcmMsgHandler =
    Option<unsafe extern "C" fn(rbuf: *const c_void, channel: *const c_char, user_data: *mut c_void)>;

type SubscribeFn =
    unsafe extern "C" fn(*mut c_void, *const c_char, LcmMsgHandler, *mut c_void) -> *mut c_void;
type SetQueueCapacityFn = unsafe extern "C" fn(*mut c_void, c_int) -> c_int;

#[derive(Clone, Copy)]
struct Real {
    subscribe: SubscribeFn,
    set_queue_capacity: SetQueueCapacityFn,
}

static REAL: OnceLock<Result<Real, String>> = OnceLock::new();
static CAPACITY: OnceLock<c_int> = OnceLock::new();
static VERBOSE: OnceLock<bool> = OnceLock::new();

/// Writes one line to stderr; never panics (unlike `eprintln!` when stderr is closed).
fn say(msg: &str) {
    let _ = writeln!(std::io::stderr(), "lcm-queue-shim: {msg}");
}

/// The next definition of `name` after this object, i.e. liblcm's.
fn next_symbol(name: &CStr) -> Result<*mut c_void, String> {
    // SAFETY: dlerror/dlsym are thread-safe in glibc; `name` is NUL-terminated. The dlerror()
    // call first clears any stale error so the one read below belongs to this lookup.
    unsafe {
        libc::dlerror();
        let p = libc::dlsym(libc::RTLD_NEXT, name.as_ptr());
        if p.is_null() {
            let err = libc::dlerror();
            let why = if err.is_null() {
                "symbol resolves to NULL".to_string()
            } else {
                CStr::from_ptr(err).to_string_lossy().into_owned()
            };
            return Err(format!("{}: {why}", name.to_string_lossy()));
        }
        Ok(p)
    }
}

fn resolve() -> Result<Real, String> {
    let sub = next_symbol(c"lcm_subscribe")?;
    let cap = next_symbol(c"lcm_subscription_set_queue_capacity")?;
    // SAFETY: both symbols are liblcm's functions with exactly these C signatures (lcm/lcm.h);
    // a non-null data pointer from dlsym for a function symbol is its entry point.
    unsafe {
        Ok(Real {
            subscribe: std::mem::transmute::<*mut c_void, SubscribeFn>(sub),
            set_queue_capacity: std::mem::transmute::<*mut c_void, SetQueueCapacityFn>(cap),
        })
    }
}

/// `CDSP_LCM_QUEUE_CAPACITY` parsed, or the default (with a warning if it was set but invalid).
pub fn capacity_from_env(value: Option<&str>) -> Result<c_int, String> {
    match value {
        None => Ok(DEFAULT_CAPACITY),
        Some(v) => match v.trim().parse::<c_int>() {
            Ok(n) if n >= 0 => Ok(n),
            _ => Err(format!(
                "CDSP_LCM_QUEUE_CAPACITY={v:?} is not a message count in 0..={} (0 = no limit); using {DEFAULT_CAPACITY}",
                c_int::MAX
            )),
        },
    }
}

fn capacity() -> c_int {
    *CAPACITY.get_or_init(|| {
        let v = std::env::var("CDSP_LCM_QUEUE_CAPACITY").ok();
        capacity_from_env(v.as_deref()).unwrap_or_else(|e| {
            say(&e);
            DEFAULT_CAPACITY
        })
    })
}

fn verbose() -> bool {
    *VERBOSE
        .get_or_init(|| std::env::var("CDSP_LCM_QUEUE_SHIM_VERBOSE").is_ok_and(|v| !v.is_empty() && v != "0"))
}

/// Replaces liblcm's `lcm_subscribe`: subscribes through the real one, then sets the new
/// subscription's queue capacity (see the crate docs). Returns what the real one returned, or
/// NULL (after a message on stderr) if liblcm's functions cannot be found.
///
/// # Safety
/// The same contract as liblcm's `lcm_subscribe`: `lcm` is a live `lcm_t*`, `channel` a
/// NUL-terminated string, `handler` and `userdata` valid for the subscription's lifetime.
#[no_mangle]
pub unsafe extern "C" fn lcm_subscribe(
    lcm: *mut c_void,
    channel: *const c_char,
    handler: LcmMsgHandler,
    userdata: *mut c_void,
) -> *mut c_void {
    let body = AssertUnwindSafe(|| {
        let real = match REAL.get_or_init(resolve) {
            Ok(r) => *r,
            Err(e) => {
                say(&format!(
                    "cannot find liblcm's functions ({e}); is the program linked against liblcm? \
                     Returning NULL from lcm_subscribe instead of subscribing with LCM's default 30-message queue"
                ));
                return std::ptr::null_mut();
            }
        };
        // SAFETY: forwarded unchanged under the caller's contract (see above).
        let sub = unsafe { (real.subscribe)(lcm, channel, handler, userdata) };
        if sub.is_null() {
            return sub;
        }
        let n = capacity();
        // SAFETY: `sub` is the live subscription liblcm just returned.
        let rc = unsafe { (real.set_queue_capacity)(sub, n) };
        if rc != 0 || verbose() {
            let ch = if channel.is_null() {
                "(null)".into()
            } else {
                // SAFETY: the real lcm_subscribe accepted it as a NUL-terminated string.
                unsafe { CStr::from_ptr(channel) }.to_string_lossy()
            };
            if rc != 0 {
                say(&format!("lcm_subscription_set_queue_capacity({ch:?}, {n}) failed with {rc}; the queue keeps its old capacity"));
            } else {
                say(&format!("subscription to {ch:?}: queue capacity {n}"));
            }
        }
        sub
    });
    match catch_unwind(body) {
        Ok(sub) => sub,
        Err(_) => {
            say("internal panic in lcm_subscribe; returning NULL");
            std::ptr::null_mut()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capacity_parsing() {
        assert_eq!(capacity_from_env(None), Ok(DEFAULT_CAPACITY));
        assert_eq!(capacity_from_env(Some("5000")), Ok(5000));
        assert_eq!(capacity_from_env(Some(" 0 ")), Ok(0));
        for bad in ["", "-1", "lots", "99999999999"] {
            let e = capacity_from_env(Some(bad)).unwrap_err();
            assert!(e.contains("CDSP_LCM_QUEUE_CAPACITY") && e.contains("using 1048576"), "{e}");
        }
    }

    #[test]
    fn missing_symbol_is_an_error_not_a_panic() {
        let e = next_symbol(c"no_such_lcm_function_anywhere").unwrap_err();
        assert!(e.contains("no_such_lcm_function_anywhere"), "{e}");
    }
}
