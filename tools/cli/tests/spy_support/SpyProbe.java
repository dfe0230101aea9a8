// A Java agent for testing lcm-spy as `tools/spy` starts it: it reads lcm-spy's own window
// instead of guessing from pixels. After a delay it writes lcm-spy's channel table (the cells as
// shown), opens the structure viewer of one channel the way a double-click does, writes the
// fields of the messages lcm-spy decoded last (read from its ChannelData by reflection),
// takes a screenshot of the X screen, and exits.
//
// Loaded with JDK_JAVA_OPTIONS="-javaagent:probe.jar=delay=6,out=DIR,open=JOINT_STATE".

import java.awt.*;
import java.awt.event.MouseEvent;
import java.awt.image.BufferedImage;
import java.io.*;
import java.lang.reflect.*;
import java.util.*;
import javax.imageio.ImageIO;
import javax.swing.*;

public class SpyProbe {
    public static void premain(String args) {
        Map<String, String> opt = new HashMap<>();
        for (String kv : args.split(",")) {
            String[] p = kv.split("=", 2);
            opt.put(p[0], p.length > 1 ? p[1] : "");
        }
        Thread t = new Thread(() -> run(opt), "spy-probe");
        t.setDaemon(true);
        t.start();
    }

    static void run(Map<String, String> opt) {
        int code = 0;
        try {
            File out = new File(opt.get("out"));
            Thread.sleep((long) (Double.parseDouble(opt.getOrDefault("delay", "6")) * 1000));
            String open = opt.get("open");
            // A loaded machine can take long to start the JVM and lcm-spy: wait (up to a minute)
            // for the table, and for the channel to open in it.
            JTable table = null;
            for (int i = 0; i < 600; i++) {
                table = onEdt(SpyProbe::findTable);
                if (table != null && (open == null || onEdt(hasRow(table, open)))) break;
                Thread.sleep(100);
            }
            if (table == null) throw new IllegalStateException("no JTable in any window");
            JTable found = table;
            write(new File(out, "table.tsv"), onEdt(() -> cells(found)));
            if (open != null) {
                SwingUtilities.invokeAndWait(() -> doubleClick(found, open));
                Thread.sleep(1500);
                // No window manager under Xvfb: every window opens at 0,0. Put the viewer beside
                // the channel table for the screenshot.
                SwingUtilities.invokeAndWait(() -> {
                    Window main = SwingUtilities.getWindowAncestor(found);
                    for (Window w : Window.getWindows()) {
                        if (w != main && w.isShowing()) w.setLocation(main.getWidth() + 8, 0);
                    }
                });
                Thread.sleep(1000);
            }
            write(new File(out, "decoded.txt"), lastDecoded(found));
            Robot robot = new Robot();
            Rectangle screen = new Rectangle(Toolkit.getDefaultToolkit().getScreenSize());
            ImageIO.write(robot.createScreenCapture(screen), "png", new File(out, "screen.png"));
        } catch (Throwable e) {
            e.printStackTrace();
            code = 3;
        }
        System.out.flush();
        Runtime.getRuntime().halt(code);
    }

    interface Call<T> { T call() throws Exception; }

    static <T> T onEdt(Call<T> c) throws Exception {
        Object[] r = new Object[1];
        Exception[] err = new Exception[1];
        SwingUtilities.invokeAndWait(() -> {
            try { r[0] = c.call(); } catch (Exception e) { err[0] = e; }
        });
        if (err[0] != null) throw err[0];
        @SuppressWarnings("unchecked") T t = (T) r[0];
        return t;
    }

    static JTable findTable() {
        for (Window w : Window.getWindows()) {
            JTable t = find(w);
            if (t != null) return t;
        }
        return null;
    }

    static JTable find(Component c) {
        if (c instanceof JTable) return (JTable) c;
        if (c instanceof Container) {
            for (Component k : ((Container) c).getComponents()) {
                JTable t = find(k);
                if (t != null) return t;
            }
        }
        return null;
    }

    static String cells(JTable t) {
        StringBuilder b = new StringBuilder();
        for (int c = 0; c < t.getColumnCount(); c++) b.append(c > 0 ? "\t" : "").append(t.getColumnName(c));
        b.append('\n');
        for (int r = 0; r < t.getRowCount(); r++) {
            for (int c = 0; c < t.getColumnCount(); c++) b.append(c > 0 ? "\t" : "").append(String.valueOf(t.getValueAt(r, c)).trim());
            b.append('\n');
        }
        return b.toString();
    }

    static Call<Boolean> hasRow(JTable t, String channel) {
        return () -> {
            for (int r = 0; r < t.getRowCount(); r++) {
                if (channel.equals(String.valueOf(t.getValueAt(r, 0)))) return true;
            }
            return false;
        };
    }

    static void doubleClick(JTable t, String channel) {
        for (int r = 0; r < t.getRowCount(); r++) {
            if (channel.equals(String.valueOf(t.getValueAt(r, 0)))) {
                Rectangle cell = t.getCellRect(r, 0, true);
                long now = System.currentTimeMillis();
                t.dispatchEvent(new MouseEvent(t, MouseEvent.MOUSE_CLICKED, now, 0, cell.x + 5, cell.y + 5, 2, false, MouseEvent.BUTTON1));
                return;
            }
        }
        throw new IllegalStateException("channel " + channel + " is not in lcm-spy's table");
    }

    /** The Spy instance behind the table (its mouse listener is an inner class of Spy). */
    static Object spy(JTable t) throws Exception {
        for (Object l : t.getMouseListeners()) {
            if (l.getClass().getName().startsWith("lcm.spy.Spy$")) {
                Field f = l.getClass().getDeclaredField("this$0");
                f.setAccessible(true);
                return f.get(l);
            }
        }
        throw new IllegalStateException("no lcm.spy.Spy listener on the table");
    }

    /** One line per channel: NAME<TAB>CLASS<TAB>fields of the last decoded message. */
    static String lastDecoded(JTable t) throws Exception {
        Object spy = spy(t);
        Field mapField = spy.getClass().getDeclaredField("channelMap");
        mapField.setAccessible(true);
        Map<?, ?> map = (Map<?, ?>) mapField.get(spy);
        StringBuilder b = new StringBuilder();
        synchronized (map) {
            for (Map.Entry<?, ?> e : new TreeMap<>(map).entrySet()) {
                Object cd = e.getValue();
                Field lastF = cd.getClass().getDeclaredField("last");
                lastF.setAccessible(true);
                Object last = lastF.get(cd);
                b.append(e.getKey()).append('\t').append(last == null ? "null" : last.getClass().getName()).append('\t');
                if (last != null) {
                    for (Field f : last.getClass().getFields()) {
                        if (Modifier.isStatic(f.getModifiers())) continue;
                        b.append(f.getName()).append('=').append(show(f.get(last))).append(' ');
                    }
                }
                b.append('\n');
            }
        }
        return b.toString();
    }

    static String show(Object v) {
        if (v == null) return "null";
        if (v.getClass().isArray()) {
            StringBuilder b = new StringBuilder("[");
            for (int i = 0; i < Array.getLength(v); i++) b.append(i > 0 ? "," : "").append(show(Array.get(v, i)));
            return b.append(']').toString();
        }
        if (v instanceof String) return "\"" + v + "\"";
        return String.valueOf(v);
    }

    static void write(File f, String s) throws IOException {
        try (Writer w = new OutputStreamWriter(new FileOutputStream(f), "UTF-8")) { w.write(s); }
    }
}
