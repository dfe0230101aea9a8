//! Drawing one frame of the spy from a [`Snapshot`] of the monitor and the [`App`] state:
//! the channel table with the node and sender panels, or one channel's last message field by
//! field beside a plot of the chosen field. Plain ratatui widgets, drawn through crossterm's
//! ANSI output (SSH and tmux need nothing else); tested on ratatui's in-memory backend.
//!
//! ```text
//! terminal.draw(|f| view::draw(f, &app, &snapshot))?;
//! ```

use super::app::{App, Screen};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Cell, Chart, Dataset, GraphType, List, ListItem, ListState, Paragraph, Row, Table,
    TableState, Wrap,
};
use ratatui::Frame;
use spy_core::expected::RateWarning;
use spy_core::fields::Field;
use spy_core::health::NodeView;
use spy_core::monitor::{ChannelRow, Monitor, SenderStats, Totals};
use spy_core::Stamp;
use std::net::SocketAddr;

/// What a frame shows about the spy itself, from outside the monitor.
pub struct Header {
    pub url: String,
    /// Datagrams the kernel dropped in the spy's socket.
    pub kernel_drops: u64,
    pub recv_buffer: usize,
    /// The spy's CPU use over the last second or so, in % of one core.
    pub cpu_percent: Option<f64>,
    /// Datagrams received but not yet processed.
    pub backlog: usize,
    /// How far back the plot reaches [s].
    pub history_s: f64,
}

/// Everything one frame shows, taken from the monitor.
pub struct Snapshot {
    pub header: Header,
    /// The channels that pass the filter, by name.
    pub rows: Vec<ChannelRow>,
    pub total_channels: usize,
    pub nodes: Vec<NodeView>,
    pub senders: Vec<(SocketAddr, SenderStats)>,
    pub totals: Totals,
    /// Messages per second over all channels (window rates summed).
    pub msgs_per_s: f64,
    /// The message screen's channel: its last message as lines, or why it has none.
    pub fields: Vec<Field>,
    pub last_error: Option<String>,
    /// The plotted field: its path and (seconds before now, value) points.
    pub plot: Option<(String, Vec<(f64, f64)>)>,
}

impl Snapshot {
    /// The monitor at `now`, as `app` wants to see it.
    pub fn take(m: &mut Monitor, app: &App, now: Stamp, header: Header) -> Snapshot {
        let all = m.rows(now);
        let total_channels = all.len();
        let msgs_per_s = all.iter().filter_map(|r| r.window.hz).sum();
        let rows: Vec<ChannelRow> =
            all.into_iter().filter(|r| app.shows(&r.name, &r.label.to_string())).collect();
        let ch = app.channel.as_ref().and_then(|c| m.channel(c));
        let fields = match (app.screen, ch.and_then(|c| c.last.as_ref())) {
            (Screen::Message, Some(v)) => spy_core::fields::flatten(v, 5000),
            _ => Vec::new(),
        };
        Snapshot {
            header,
            rows,
            total_channels,
            nodes: m.nodes(now),
            senders: m.senders().iter().map(|(a, st)| (*a, st.clone())).collect(),
            totals: m.totals(),
            msgs_per_s,
            fields,
            last_error: ch.and_then(|c| c.last_error.clone()),
            plot: m.watched().map(|w| {
                (w.path.to_string(), w.points.iter().map(|(t, v)| (t.secs_since(now), *v)).collect())
            }),
        }
    }
}

fn opt(x: Option<f64>, scale: f64, prec: usize) -> String {
    x.map_or("-".into(), |v| format!("{:.*}", prec, v * scale))
}

fn bytes(n: usize) -> String {
    if n >= 1 << 20 {
        format!("{} MiB", n >> 20)
    } else {
        format!("{} KiB", n >> 10)
    }
}

/// Draws the whole frame.
pub fn draw(f: &mut Frame<'_>, app: &App, s: &Snapshot) {
    let [head, body, foot] =
        Layout::vertical([Constraint::Length(1), Constraint::Min(4), Constraint::Length(1)]).areas(f.area());
    f.render_widget(Paragraph::new(header(app, s)), head);
    match app.screen {
        Screen::Table => {
            let panel = (s.nodes.len().max(s.senders.len()).max(1) as u16 + 3).min(body.height / 2).max(4);
            let [table, panels] =
                Layout::vertical([Constraint::Min(3), Constraint::Length(panel)]).areas(body);
            draw_channels(f, app, s, table);
            let [nodes, senders] =
                Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(panels);
            draw_nodes(f, s, nodes);
            draw_senders(f, s, senders);
        }
        Screen::Message => draw_message(f, app, s, body),
    }
    let keys = match (app.editing, app.screen) {
        (true, _) => "type to filter by channel or type   Enter keep   Esc clear",
        (false, Screen::Table) => {
            "Up/Down select   Enter last message   / filter   Esc clear filter   q quit"
        }
        (false, Screen::Message) => "Up/Down field   Enter plot a numeric field   Esc back   q quit",
    };
    f.render_widget(Paragraph::new(keys).style(Style::new().fg(Color::DarkGray)), foot);
}

fn header(app: &App, s: &Snapshot) -> Line<'static> {
    let warn = |bad: bool| if bad { Style::new().fg(Color::Red) } else { Style::new() };
    let mut spans = vec![
        Span::styled("cdsp spy ", Style::new().add_modifier(Modifier::BOLD)),
        Span::raw(format!("{}  {:.0} msg/s  {} datagrams, ", s.header.url, s.msgs_per_s, s.totals.datagrams)),
        Span::styled(format!("{} bad", s.totals.bad), warn(s.totals.bad > 0)),
        Span::raw("  kernel drops "),
        Span::styled(s.header.kernel_drops.to_string(), warn(s.header.kernel_drops > 0)),
        Span::raw(format!(
            "  rcvbuf {}  cpu {}%  backlog {}",
            bytes(s.header.recv_buffer),
            opt(s.header.cpu_percent, 1.0, 1),
            s.header.backlog
        )),
    ];
    if app.editing || !app.filter.is_empty() {
        spans.push(Span::styled(
            format!("  filter: {}{}", app.filter, if app.editing { "_" } else { "" }),
            Style::new().fg(Color::Yellow),
        ));
    }
    Line::from(spans)
}

fn warning_cell(w: &Option<RateWarning>) -> Cell<'static> {
    match w {
        None => Cell::from(""),
        Some(w @ RateWarning::Stopped { .. }) => Cell::from(w.to_string()).style(Style::new().fg(Color::Red)),
        Some(w) => Cell::from(w.to_string()).style(Style::new().fg(Color::Yellow)),
    }
}

fn draw_channels(f: &mut Frame<'_>, app: &App, s: &Snapshot, area: Rect) {
    let names: Vec<String> = s.rows.iter().map(|r| r.name.clone()).collect();
    let head = [
        "Channel", "Type", "Count", "Hz", "Expect", "p50 ms", "p99 ms", "Jitter", "KB/s", "Undec", "Warning",
    ];
    let rows = s.rows.iter().map(|r| {
        let undec = Cell::from(r.undecodable.to_string()).style(if r.undecodable > 0 {
            Style::new().fg(Color::Yellow)
        } else {
            Style::new()
        });
        Row::new(vec![
            Cell::from(r.name.clone()),
            Cell::from(r.label.to_string()),
            Cell::from(r.count.to_string()),
            Cell::from(opt(r.window.hz, 1.0, 1)),
            Cell::from(r.expected.map_or(String::new(), |e| format!("{:.0}", e.hz()))),
            Cell::from(opt(r.window.p50_s, 1e3, 2)),
            Cell::from(opt(r.window.p99_s, 1e3, 2)),
            Cell::from(opt(r.window.jitter_s, 1e3, 2)),
            Cell::from(format!("{:.1}", r.window.bytes_per_s / 1024.0)),
            undec,
            warning_cell(&r.warning),
        ])
    });
    let name_w = s.rows.iter().map(|r| r.name.len()).max().unwrap_or(7).clamp(7, 40) as u16;
    let type_w = s.rows.iter().map(|r| r.label.to_string().len()).max().unwrap_or(4).clamp(4, 36) as u16;
    let widths = [
        Constraint::Length(name_w),
        Constraint::Length(type_w),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(6),
        Constraint::Length(7),
        Constraint::Length(7),
        Constraint::Length(7),
        Constraint::Length(8),
        Constraint::Length(6),
        Constraint::Min(8),
    ];
    let title = format!(" Channels ({} of {}) ", s.rows.len(), s.total_channels);
    let table = Table::new(rows, widths)
        .header(Row::new(head).style(Style::new().add_modifier(Modifier::BOLD)))
        .block(Block::bordered().title(title))
        .row_highlight_style(Style::new().add_modifier(Modifier::REVERSED))
        .highlight_symbol(">");
    let mut state = TableState::default().with_selected(app.selected_index(&names));
    f.render_stateful_widget(table, area, &mut state);
}

fn draw_nodes(f: &mut Frame<'_>, s: &Snapshot, area: Rect) {
    let rows = s.nodes.iter().map(|n| {
        let state = match (n.stale, n.state.as_str()) {
            (true, _) | (_, "FAILED") => Style::new().fg(Color::Red),
            (_, "DEGRADED" | "STOPPING" | "STARTING") => Style::new().fg(Color::Yellow),
            _ => Style::new().fg(Color::Green),
        };
        Row::new(vec![
            Cell::from(n.node.clone()),
            Cell::from(if n.stale { format!("STALE {}", n.state) } else { n.state.clone() }).style(state),
            Cell::from(format!("{:.1} s", n.age_s)),
            Cell::from(n.status.clone()),
        ])
    });
    let widths = [Constraint::Length(16), Constraint::Length(15), Constraint::Length(8), Constraint::Min(10)];
    let t = Table::new(rows, widths)
        .header(Row::new(["Node", "State", "Age", "Status"]).style(Style::new().add_modifier(Modifier::BOLD)))
        .block(Block::bordered().title(format!(" Nodes ({}) ", s.nodes.len())));
    f.render_widget(t, area);
}

fn draw_senders(f: &mut Frame<'_>, s: &Snapshot, area: Rect) {
    let rows = s.senders.iter().map(|(addr, st)| {
        let red = |bad: bool| if bad { Style::new().fg(Color::Red) } else { Style::new() };
        Row::new(vec![
            Cell::from(addr.to_string()),
            Cell::from(st.sequence.received.to_string()),
            Cell::from(st.sequence.lost.to_string()).style(red(st.sequence.lost > 0)),
            Cell::from(st.sequence.reordered.to_string()),
            Cell::from(st.bad.to_string()).style(red(st.bad > 0)),
            Cell::from(st.channels.iter().cloned().collect::<Vec<_>>().join(",")),
        ])
    });
    let widths = [
        Constraint::Length(21),
        Constraint::Length(9),
        Constraint::Length(6),
        Constraint::Length(9),
        Constraint::Length(5),
        Constraint::Min(8),
    ];
    let t = Table::new(rows, widths)
        .header(
            Row::new(["Sender", "Received", "Lost", "Reordered", "Bad", "Channels"])
                .style(Style::new().add_modifier(Modifier::BOLD)),
        )
        .block(Block::bordered().title(format!(" Senders ({}) ", s.senders.len())));
    f.render_widget(t, area);
}

fn draw_message(f: &mut Frame<'_>, app: &App, s: &Snapshot, area: Rect) {
    let [left, right] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(area);
    let channel = app.channel.clone().unwrap_or_default();
    let row = s.rows.iter().find(|r| r.name == channel);
    let title = match row {
        Some(r) => format!(" {} | {} | {} msgs | {} Hz ", r.name, r.label, r.count, opt(r.window.hz, 1.0, 1)),
        None => format!(" {channel} "),
    };
    let block = Block::bordered().title(title);
    if s.fields.is_empty() {
        let text = s.last_error.clone().unwrap_or_else(|| "no message decoded yet".into());
        f.render_widget(Paragraph::new(text).wrap(Wrap { trim: false }).block(block), left);
    } else {
        let items = s.fields.iter().map(|fl| {
            let style = if fl.numeric { Style::new() } else { Style::new().fg(Color::Cyan) };
            ListItem::new(Line::from(vec![
                Span::raw(format!("{} = ", fl.path)),
                Span::styled(fl.text.clone(), style),
            ]))
        });
        let list = List::new(items)
            .block(block)
            .highlight_style(Style::new().add_modifier(Modifier::REVERSED))
            .highlight_symbol(">");
        let mut state = ListState::default().with_selected(Some(app.field.min(s.fields.len() - 1)));
        f.render_stateful_widget(list, left, &mut state);
    }
    match &s.plot {
        None => {
            let p =
                Paragraph::new("Select a numeric field and press Enter to plot it over the last seconds.")
                    .wrap(Wrap { trim: true })
                    .block(Block::bordered().title(" Plot "));
            f.render_widget(p, right);
        }
        Some((path, points)) => draw_plot(f, path, points, s.header.history_s, right),
    }
}

fn draw_plot(f: &mut Frame<'_>, path: &str, points: &[(f64, f64)], history_s: f64, area: Rect) {
    let (lo, hi) =
        points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    let (lo, hi) = if !lo.is_finite() {
        (0.0, 1.0)
    } else if hi - lo < 1e-12 {
        (lo - 0.5_f64.max(lo.abs() * 0.01), hi + 0.5_f64.max(hi.abs() * 0.01))
    } else {
        let m = (hi - lo) * 0.05;
        (lo - m, hi + m)
    };
    let last = points.last().map_or("-".into(), |p| format!("{:.6}", p.1));
    let data = Dataset::default().marker(Marker::Braille).graph_type(GraphType::Line).data(points);
    let label = |x: f64| format!("{x:.3}");
    let chart = Chart::new(vec![data])
        .block(Block::bordered().title(format!(" {path}: {last} ({} points) ", points.len())))
        .x_axis(
            Axis::default()
                .bounds([-history_s, 0.0])
                .labels([format!("-{history_s:.0} s"), "now".to_string()]),
        )
        .y_axis(Axis::default().bounds([lo, hi]).labels([label(lo), label((lo + hi) / 2.0), label(hi)]));
    f.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;
    use spy_core::datagram::craft;

    fn text(t: &Terminal<TestBackend>) -> String {
        let b = t.backend().buffer();
        (0..b.area.height)
            .map(|y| (0..b.area.width).map(|x| b[(x, y)].symbol().to_string()).collect::<String>() + "\n")
            .collect()
    }

    fn snapshot(m: &mut Monitor, app: &App, now: Stamp) -> Snapshot {
        let header = Header {
            url: "udpm://239.255.76.67:7667".into(),
            kernel_drops: 0,
            recv_buffer: 8 << 20,
            cpu_percent: Some(1.5),
            backlog: 0,
            history_s: 10.0,
        };
        Snapshot::take(m, app, now, header)
    }

    #[test]
    fn the_table_shows_channels_nodes_senders_and_the_message_screen_fields() {
        use lcmtypes::{cdsp, LcmMessage};
        let mut m = Monitor::with_defaults();
        let from = "127.0.0.1:4242".parse().unwrap();
        for i in 0..50 {
            let e = cdsp::EndpointState {
                utime: i,
                arm: "right".into(),
                position: [0.25, i as f64, 0.0],
                orientation: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            m.ingest(
                Stamp(i * 10_000),
                from,
                &craft::short(i as u32, "ENDPOINT_STATE", &e.encode().unwrap()),
            );
        }
        let hb =
            cdsp::Heartbeat { node: "trainer".into(), state: 1, status: "idle".into(), ..Default::default() };
        m.ingest(Stamp(490_000), from, &craft::short(60, "HEARTBEAT_TRAINER", &hb.encode().unwrap()));
        m.ingest(Stamp(495_000), from, &craft::short(61, "MYSTERY", &[0xab; 12]));
        let now = Stamp(500_000);
        let mut app = App::default();
        let mut t = Terminal::new(TestBackend::new(160, 30)).unwrap();
        t.draw(|f| draw(f, &app, &snapshot(&mut m, &app, now))).unwrap();
        let screen = text(&t);
        assert!(screen.contains("Channels (3 of 3)"), "{screen}");
        assert!(screen.contains(">ENDPOINT_STATE") && screen.contains("cdsp.endpoint_state_t"), "{screen}");
        assert!(screen.contains("?? 0xabababababababab"), "{screen}");
        assert!(
            screen.contains("trainer") && screen.contains("RUNNING") && screen.contains("idle"),
            "{screen}"
        );
        assert!(screen.contains("127.0.0.1:4242") && screen.contains("Lost"), "{screen}");
        // lost: sequence numbers 50..59 never came
        let line = screen.lines().find(|l| l.contains("127.0.0.1:4242")).unwrap();
        let sender: Vec<&str> = line[line.find("127.0.0.1:4242").unwrap()..].split_whitespace().collect();
        assert_eq!(sender[..5], ["127.0.0.1:4242", "52", "10", "0", "0"]);

        app.channel = Some("ENDPOINT_STATE".into());
        app.screen = Screen::Message;
        app.field = 7; // fields in name order: angular_velocity[0..2], arm, linear_velocity[0..2], orientation[0]
        m.watch("ENDPOINT_STATE", "position[1]".parse().unwrap());
        t.draw(|f| draw(f, &app, &snapshot(&mut m, &app, now))).unwrap();
        let screen = text(&t);
        assert!(screen.contains("arm = \"right\""), "{screen}");
        assert!(screen.contains(">orientation[0] = 1.0"), "{screen}");
        assert!(screen.contains("position[1] = 49.0"), "{screen}");
        assert!(screen.contains("position[1]: 49.000000 (50 points)"), "{screen}");

        app.filter = "myst".into();
        app.channel = Some("MYSTERY".into());
        t.draw(|f| draw(f, &app, &snapshot(&mut m, &app, now))).unwrap();
        let screen = text(&t);
        assert!(screen.contains("none of the known types"), "{screen}");
        assert!(screen.contains("filter: myst"), "{screen}");
    }
}
