//! What the person at the terminal has chosen: the screen, the channel filter, the selected
//! channel and field. Pure: keys in, commands out, so it is tested without a terminal.
//!
//! Keys: `↑`/`↓` (or `k`/`j`), `PgUp`/`PgDn`, `Home`/`End` move; `Enter` opens the selected
//! channel's last message, and on a numeric field plots it; `/` edits the filter (typing,
//! `Backspace`, `Enter` keeps it, `Esc` clears it); `Esc` goes back; `q` or `Ctrl-C` quits.
//!
//! ```text
//! let mut app = App::default();
//! let cmd = app.on_key(key(KeyCode::Enter), &channel_names, &fields);
//! ```

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use spy_core::fields::{Field, FieldPath};

/// Which screen is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Screen {
    /// The channel table with the node and sender panels.
    #[default]
    Table,
    /// One channel's last message, field by field, and the plot.
    Message,
}

/// What the monitor should do after a key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    Quit,
    /// Plot this field of this channel.
    Watch {
        channel: String,
        path: FieldPath,
    },
    /// Stop plotting.
    Unwatch,
}

/// The UI's state.
#[derive(Debug, Clone, Default)]
pub struct App {
    pub screen: Screen,
    /// Only channels whose name or type contains this text (case-insensitive).
    pub filter: String,
    /// The filter is being typed.
    pub editing: bool,
    /// The selected channel, by name, so the selection stays put as channels appear.
    pub channel: Option<String>,
    /// The selected line of the message screen.
    pub field: usize,
}

const PAGE: usize = 10;

fn moved(i: usize, len: usize, key: KeyCode) -> Option<usize> {
    if len == 0 {
        return None;
    }
    let last = len - 1;
    Some(match key {
        KeyCode::Up | KeyCode::Char('k') => i.saturating_sub(1),
        KeyCode::Down | KeyCode::Char('j') => (i + 1).min(last),
        KeyCode::PageUp => i.saturating_sub(PAGE),
        KeyCode::PageDown => (i + PAGE).min(last),
        KeyCode::Home | KeyCode::Char('g') => 0,
        KeyCode::End | KeyCode::Char('G') => last,
        _ => return None,
    })
}

impl App {
    /// Whether a channel passes the filter.
    pub fn shows(&self, name: &str, type_label: &str) -> bool {
        let f = self.filter.to_lowercase();
        f.is_empty() || name.to_lowercase().contains(&f) || type_label.to_lowercase().contains(&f)
    }

    /// The index of the selected channel among `names` (the filtered table), defaulting to the
    /// first.
    pub fn selected_index(&self, names: &[String]) -> Option<usize> {
        if names.is_empty() {
            return None;
        }
        Some(self.channel.as_ref().and_then(|c| names.iter().position(|n| n == c)).unwrap_or(0))
    }

    /// Handles one key. `names` are the channels the table shows (filtered, in order);
    /// `fields` the lines of the message screen.
    pub fn on_key(&mut self, key: KeyEvent, names: &[String], fields: &[Field]) -> Option<Command> {
        if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
            return Some(Command::Quit);
        }
        if self.editing {
            match key.code {
                KeyCode::Enter => self.editing = false,
                KeyCode::Esc => {
                    self.editing = false;
                    self.filter.clear();
                }
                KeyCode::Backspace => {
                    self.filter.pop();
                }
                KeyCode::Char(c) => self.filter.push(c),
                _ => {}
            }
            return None;
        }
        match (self.screen, key.code) {
            (_, KeyCode::Char('q')) => Some(Command::Quit),
            (Screen::Table, KeyCode::Char('/')) => {
                self.editing = true;
                None
            }
            (Screen::Table, KeyCode::Esc) => {
                self.filter.clear();
                None
            }
            (Screen::Table, KeyCode::Enter) => {
                if let Some(i) = self.selected_index(names) {
                    self.channel = Some(names[i].clone());
                    self.screen = Screen::Message;
                    self.field = 0;
                }
                None
            }
            (Screen::Table, code) => {
                let i = self.selected_index(names)?;
                let j = moved(i, names.len(), code)?;
                self.channel = Some(names[j].clone());
                None
            }
            (Screen::Message, KeyCode::Esc | KeyCode::Backspace | KeyCode::Left) => {
                self.screen = Screen::Table;
                Some(Command::Unwatch)
            }
            (Screen::Message, KeyCode::Enter | KeyCode::Char('p')) => {
                let f = fields.get(self.field)?;
                let channel = self.channel.clone()?;
                f.numeric.then(|| Command::Watch { channel, path: f.path.clone() })
            }
            (Screen::Message, code) => {
                self.field = moved(self.field, fields.len(), code)?;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::crossterm::event::KeyEventKind;

    fn key(code: KeyCode) -> KeyEvent {
        KeyEvent::new(code, KeyModifiers::NONE)
    }

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn field(path: &str, numeric: bool) -> Field {
        Field { path: path.parse().unwrap(), text: "1".into(), numeric }
    }

    #[test]
    fn selection_follows_the_channel_not_the_row() {
        let mut app = App::default();
        let n = names(&["A", "C"]);
        assert_eq!(app.selected_index(&n), Some(0));
        app.on_key(key(KeyCode::Down), &n, &[]);
        assert_eq!(app.channel.as_deref(), Some("C"));
        // A new channel B appears above C: C stays selected.
        assert_eq!(app.selected_index(&names(&["A", "B", "C"])), Some(2));
        app.on_key(key(KeyCode::Down), &n, &[]);
        assert_eq!(app.channel.as_deref(), Some("C"), "stops at the last row");
        app.on_key(key(KeyCode::Home), &n, &[]);
        assert_eq!(app.channel.as_deref(), Some("A"));
        assert_eq!(app.on_key(key(KeyCode::Down), &[], &[]), None);
    }

    #[test]
    fn the_filter_is_typed_kept_and_cleared() {
        let mut app = App::default();
        for c in [
            KeyCode::Char('/'),
            KeyCode::Char('J'),
            KeyCode::Char('x'),
            KeyCode::Backspace,
            KeyCode::Char('o'),
        ] {
            app.on_key(key(c), &[], &[]);
        }
        assert!(app.editing);
        // 'q' while typing is text, not quit.
        assert_eq!(app.on_key(key(KeyCode::Char('q')), &[], &[]), None);
        app.on_key(key(KeyCode::Enter), &[], &[]);
        assert_eq!((app.filter.as_str(), app.editing), ("Joq", false));
        app.filter = "joint".into();
        assert!(app.shows("JOINT_STATE", "cdsp.joint_state_t"));
        assert!(app.shows("X", "cdsp.joint_command_t"));
        assert!(!app.shows("ENDPOINT_STATE", "cdsp.endpoint_state_t"));
        app.on_key(key(KeyCode::Esc), &[], &[]);
        assert!(app.filter.is_empty());
    }

    #[test]
    fn enter_opens_the_message_and_plots_numeric_fields_only() {
        let mut app = App::default();
        let n = names(&["JOINT_STATE"]);
        let f = [field("name", false), field("position[0]", true)];
        app.on_key(key(KeyCode::Enter), &n, &f);
        assert_eq!((app.screen, app.channel.as_deref()), (Screen::Message, Some("JOINT_STATE")));
        assert_eq!(app.on_key(key(KeyCode::Enter), &n, &f), None, "a string is not plotted");
        app.on_key(key(KeyCode::Down), &n, &f);
        assert_eq!(
            app.on_key(key(KeyCode::Enter), &n, &f),
            Some(Command::Watch { channel: "JOINT_STATE".into(), path: "position[0]".parse().unwrap() })
        );
        assert_eq!(app.on_key(key(KeyCode::Esc), &n, &f), Some(Command::Unwatch));
        assert_eq!(app.screen, Screen::Table);
        assert_eq!(app.on_key(key(KeyCode::Char('q')), &n, &f), Some(Command::Quit));
        let ctrl_c = KeyEvent {
            kind: KeyEventKind::Press,
            ..KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)
        };
        assert_eq!(app.on_key(ctrl_c, &n, &f), Some(Command::Quit));
    }
}
