//! `cdsp spy`'s terminal UI driven through tmux, as a person over SSH would use it: keys sent
//! with `send-keys`, the screen read with `capture-pane`. Known traffic comes from the Python
//! publisher on real udpm. Set `CDSP_SPY_TUI_CAPTURE=FILE` to keep the final screen (with its
//! colours, `capture-pane -e`) for the docs' screenshot. Port: 7864.

#[path = "spy_support/mod.rs"]
mod support;

use lcmtypes::{cdsp, LcmMessage};
use std::process::Command;
use std::time::{Duration, Instant};
use support::*;

/// A tmux server of this test's own (`-L`), so it touches no one else's sessions.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn cmd(&self, args: &[&str]) -> std::process::Output {
        Command::new("tmux")
            .args(["-L", &self.socket, "-f", "/dev/null"])
            .args(args)
            .output()
            .expect("tmux is missing: apt-get install tmux (tools/setup.sh installs it)")
    }

    fn capture(&self, escapes: bool) -> String {
        let mut args = vec!["capture-pane", "-p", "-t", "spy"];
        if escapes {
            args.push("-e");
        }
        String::from_utf8_lossy(&self.cmd(&args).stdout).into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        for k in keys {
            assert!(self.cmd(&["send-keys", "-t", "spy", k]).status.success(), "send-keys {k}");
            std::thread::sleep(Duration::from_millis(60));
        }
    }

    /// Waits until the screen shows every one of `texts`.
    fn wait_for(&self, texts: &[&str], what: &str) -> String {
        let end = Instant::now() + Duration::from_secs(20);
        loop {
            let screen = self.capture(false);
            if texts.iter().all(|t| screen.contains(t)) {
                return screen;
            }
            assert!(Instant::now() < end, "{what}: the screen never showed {texts:?}:\n{screen}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn alive(&self) -> bool {
        self.cmd(&["has-session", "-t", "spy"]).status.success()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd(&["kill-server"]);
    }
}

#[test]
fn the_terminal_ui_in_tmux_shows_the_channel_table_and_a_decoded_message() {
    let dir = tempfile::tempdir().unwrap();
    let url = url(7864);
    let js: Vec<Vec<u8>> = (0..600)
        .map(|i| {
            cdsp::JointState {
                utime: i,
                arm: "left".into(),
                mode: cdsp::JointState::POSITION,
                clamped: false,
                num_joints: 2,
                name: vec!["left_s0".into(), "left_s1".into()],
                position: vec![0.5 + 0.001 * i as f64, -0.25],
                velocity: vec![0.0, 0.0],
                effort: vec![0.0, 0.0],
            }
            .encode()
            .unwrap()
        })
        .collect();
    let hb: Vec<Vec<u8>> = (0..60)
        .map(|i| {
            cdsp::Heartbeat {
                utime: i * 200_000,
                node: "publisher".into(),
                state: cdsp::Heartbeat::RUNNING,
                status: "publishing".into(),
                sequence: i,
                ..Default::default()
            }
            .encode()
            .unwrap()
        })
        .collect();
    let tmux = Tmux { socket: format!("cdsp-spy-test-{}", std::process::id()) };
    let spy = format!("{} spy --lcm-url '{url}' --window 2", env!("CARGO_BIN_EXE_cdsp"));
    let st = tmux.cmd(&["new-session", "-d", "-s", "spy", "-x", "160", "-y", "40", &spy]);
    assert!(st.status.success(), "tmux new-session: {}", String::from_utf8_lossy(&st.stderr));
    tmux.wait_for(&["cdsp spy", "Channels (0 of 0)"], "the spy starts");
    let _publisher = publish(
        &url,
        &[
            Stream { channel: "JOINT_STATE".into(), hz: 50.0, payloads: js },
            Stream { channel: "HEARTBEAT_PUBLISHER".into(), hz: 5.0, payloads: hb },
        ],
        dir.path(),
    );
    let table = tmux.wait_for(
        &[
            "JOINT_STATE",
            "cdsp.joint_state_t",
            "HEARTBEAT_PUBLISHER",
            "Channels (2 of 2)",
            "publisher",
            "RUNNING",
        ],
        "the channel table",
    );
    assert!(table.contains("Senders (1)"), "{table}");

    // Filter to the joint states, open the last message, plot position[0].
    tmux.keys(&["/", "j", "o", "i", "n", "t", "Enter"]);
    tmux.wait_for(&["filter: joint", "Channels (1 of 2)"], "the filter");
    tmux.keys(&["Enter"]);
    let msg =
        tmux.wait_for(&["arm = \"left\"", "name[1] = \"left_s1\"", "position[1] = -0.25"], "the message");
    assert!(msg.contains("JOINT_STATE | cdsp.joint_state_t"), "{msg}");
    // Fields in name order: arm, clamped, effort[0], effort[1], mode, name[0], name[1],
    // num_joints, position[0].
    tmux.keys(&["Down"; 8]);
    tmux.keys(&["Enter"]);
    tmux.wait_for(&["position[0]: 0.", "points)"], "the plot");
    if let Some(path) = std::env::var_os("CDSP_SPY_TUI_CAPTURE") {
        std::thread::sleep(Duration::from_secs(2));
        std::fs::write(path, tmux.capture(true)).unwrap();
    }
    tmux.keys(&["Escape"]);
    tmux.wait_for(&["Channels (1 of 2)"], "back to the table");
    tmux.keys(&["q"]);
    let end = Instant::now() + Duration::from_secs(5);
    while tmux.alive() {
        assert!(Instant::now() < end, "q did not quit the spy");
        std::thread::sleep(Duration::from_millis(50));
    }
}
