// Renders a terminal capture with ANSI colours (`tmux capture-pane -p -e`) to a PNG, one cell per
// character in DejaVu Sans Mono, so a screenshot of `cdsp spy` can be made without a display.
// Handles the SGR codes tmux emits: reset, bold, reverse, 16 / 256 / 24-bit colours. Box-drawing
// lines and Braille dots (the plot) are drawn as shapes: fonts lack some of them.
//
//   java docs/monitoring/AnsiPng.java capture.ansi out.png

import java.awt.*;
import java.awt.image.BufferedImage;
import java.io.File;
import java.nio.charset.StandardCharsets;
import java.nio.file.Files;
import java.util.ArrayList;
import java.util.List;
import javax.imageio.ImageIO;

public class AnsiPng {
    static final Color FG = new Color(0xd0, 0xd0, 0xd0), BG = new Color(0x1c, 0x1c, 0x1c);
    static final int[] BASE = {0x000000, 0xcd3131, 0x0dbc79, 0xe5e510, 0x2472c8, 0xbc3fbc, 0x11a8cd, 0xe5e5e5,
        0x666666, 0xf14c4c, 0x23d18b, 0xf5f543, 0x3b8eea, 0xd670d6, 0x29b8db, 0xffffff};

    static final class Cell {
        final int ch; final Color fg, bg; final boolean bold;
        Cell(int ch, Color fg, Color bg, boolean bold) { this.ch = ch; this.fg = fg; this.bg = bg; this.bold = bold; }
    }

    static Color c256(int n) {
        if (n < 16) return new Color(BASE[n]);
        if (n < 232) {
            n -= 16;
            int[] v = {0, 95, 135, 175, 215, 255};
            return new Color(v[n / 36], v[n / 6 % 6], v[n % 6]);
        }
        int g = 8 + 10 * (n - 232);
        return new Color(g, g, g);
    }

    /** Draws a box-drawing or Braille character; false for any other. */
    static boolean shape(Graphics2D g, int ch, int x, int y, int w, int h) {
        if (ch >= 0x2800 && ch <= 0x28ff) {
            int bits = ch - 0x2800;
            int[][] dot = {{0, 0}, {0, 1}, {0, 2}, {1, 0}, {1, 1}, {1, 2}, {0, 3}, {1, 3}};
            int r = Math.max(2, w / 4);
            for (int k = 0; k < 8; k++) {
                if ((bits & (1 << k)) != 0) {
                    int cx = x + w * (1 + 2 * dot[k][0]) / 4, cy = y + h * (1 + 2 * dot[k][1]) / 8;
                    g.fillOval(cx - r / 2, cy - r / 2, r, r);
                }
            }
            return true;
        }
        // left, right, up, down arms of the light box-drawing characters
        String arms;
        switch (ch) {
            case 0x2500: arms = "lr"; break;
            case 0x2502: arms = "ud"; break;
            case 0x250c: arms = "rd"; break;
            case 0x2510: arms = "ld"; break;
            case 0x2514: arms = "ru"; break;
            case 0x2518: arms = "lu"; break;
            case 0x251c: arms = "rud"; break;
            case 0x2524: arms = "lud"; break;
            case 0x252c: arms = "lrd"; break;
            case 0x2534: arms = "lru"; break;
            case 0x253c: arms = "lrud"; break;
            default: return false;
        }
        int cx = x + w / 2, cy = y + h / 2;
        if (arms.contains("l")) g.drawLine(x, cy, cx, cy);
        if (arms.contains("r")) g.drawLine(cx, cy, x + w - 1, cy);
        if (arms.contains("u")) g.drawLine(cx, y, cx, cy);
        if (arms.contains("d")) g.drawLine(cx, cy, cx, y + h - 1);
        return true;
    }

    public static void main(String[] args) throws Exception {
        String text = new String(Files.readAllBytes(new File(args[0]).toPath()), StandardCharsets.UTF_8);
        List<List<Cell>> lines = new ArrayList<>();
        List<Cell> line = new ArrayList<>();
        Color fg = null, bg = null;
        boolean bold = false, reverse = false;
        int i = 0;
        while (i < text.length()) {
            int cp = text.codePointAt(i);
            if (cp == 0x1b && i + 1 < text.length() && text.charAt(i + 1) == '[') {
                int end = i + 2;
                while (end < text.length() && !Character.isLetter(text.charAt(end))) end++;
                if (end < text.length() && text.charAt(end) == 'm') {
                    String[] ps = text.substring(i + 2, end).split(";", -1);
                    for (int k = 0; k < ps.length; k++) {
                        int p = ps[k].isEmpty() ? 0 : Integer.parseInt(ps[k]);
                        if (p == 0) { fg = null; bg = null; bold = false; reverse = false; }
                        else if (p == 1) bold = true;
                        else if (p == 22) bold = false;
                        else if (p == 7) reverse = true;
                        else if (p == 27) reverse = false;
                        else if (p >= 30 && p <= 37) fg = new Color(BASE[p - 30]);
                        else if (p >= 90 && p <= 97) fg = new Color(BASE[p - 90 + 8]);
                        else if (p >= 40 && p <= 47) bg = new Color(BASE[p - 40]);
                        else if (p >= 100 && p <= 107) bg = new Color(BASE[p - 100 + 8]);
                        else if (p == 39) fg = null;
                        else if (p == 49) bg = null;
                        else if ((p == 38 || p == 48) && k + 1 < ps.length) {
                            Color c;
                            if (ps[k + 1].equals("5")) { c = c256(Integer.parseInt(ps[k + 2])); k += 2; }
                            else { c = new Color(Integer.parseInt(ps[k + 2]), Integer.parseInt(ps[k + 3]), Integer.parseInt(ps[k + 4])); k += 4; }
                            if (p == 38) fg = c; else bg = c;
                        }
                    }
                }
                i = end + 1;
                continue;
            }
            i += Character.charCount(cp);
            if (cp == '\n') { lines.add(line); line = new ArrayList<>(); continue; }
            Color f = fg == null ? FG : fg, b = bg == null ? BG : bg;
            line.add(reverse ? new Cell(cp, b, f, bold) : new Cell(cp, f, b, bold));
        }
        if (!line.isEmpty()) lines.add(line);
        int cols = lines.stream().mapToInt(List::size).max().orElse(1);
        Font plain = new Font("DejaVu Sans Mono", Font.PLAIN, 14), heavy = plain.deriveFont(Font.BOLD);
        BufferedImage probe = new BufferedImage(1, 1, BufferedImage.TYPE_INT_RGB);
        FontMetrics fm = probe.createGraphics().getFontMetrics(plain);
        int cw = fm.charWidth('M'), chh = fm.getHeight(), pad = 8;
        BufferedImage img = new BufferedImage(cols * cw + 2 * pad, lines.size() * chh + 2 * pad, BufferedImage.TYPE_INT_RGB);
        Graphics2D g = img.createGraphics();
        g.setRenderingHint(RenderingHints.KEY_TEXT_ANTIALIASING, RenderingHints.VALUE_TEXT_ANTIALIAS_ON);
        g.setColor(BG);
        g.fillRect(0, 0, img.getWidth(), img.getHeight());
        for (int y = 0; y < lines.size(); y++) {
            for (int x = 0; x < lines.get(y).size(); x++) {
                Cell c = lines.get(y).get(x);
                int px = pad + x * cw, py = pad + y * chh;
                g.setColor(c.bg);
                g.fillRect(px, py, cw, chh);
                g.setColor(c.fg);
                if (!shape(g, c.ch, px, py, cw, chh)) {
                    g.setFont(c.bold ? heavy : plain);
                    g.drawString(new String(Character.toChars(c.ch)), px, py + fm.getAscent());
                }
            }
        }
        ImageIO.write(img, "png", new File(args[1]));
    }
}
