// Small inline-SVG charts for the HTML reports (calmon report, calmon assess): no script, no
// network, styled by CSS classes that the page defines. A plot has a numeric x axis (time) and y
// axis with 1-2-5 ticks, and draws, in this order: shaded x spans (states), bands (lo..hi, NaN
// breaks them), horizontal reference lines, lines (NaN breaks them), vertical markers (alerts).
// Every span, band, line and marker may carry a title, shown by the browser on hover.
#pragma once

#include <string>
#include <vector>

namespace calmon::svg {

/// Text for an XML element or attribute.
std::string escape(const std::string& text);

/// Ticks at 1, 2 or 5 times a power of ten covering [lo, hi], about `target` of them.
std::vector<double> nice_ticks(double lo, double hi, int target = 6);

struct Span {
  double x0 = 0.0, x1 = 0.0;
  std::string css;    // class of the rect
  std::string title;
};
struct Band {
  std::vector<double> x, lo, hi;
  std::string css;
  std::string title;
};
struct Line {
  std::vector<double> x, y;
  std::string css;
  std::string title;
};
struct HLine {
  double y = 0.0;
  std::string css;
  std::string title;
};
struct Marker {
  double x = 0.0;
  std::string css;
  std::string title;
};
struct Point {
  double x = 0.0, y = 0.0;
  std::string css;
  std::string title;
};

class Plot {
 public:
  Plot(std::string title, std::string x_label, std::string y_label)
      : title_(std::move(title)), x_label_(std::move(x_label)), y_label_(std::move(y_label)) {}
  void add(Span s) { spans_.push_back(std::move(s)); }
  void add(Band b) { bands_.push_back(std::move(b)); }
  void add(Line l) { lines_.push_back(std::move(l)); }
  void add(HLine h) { hlines_.push_back(std::move(h)); }
  void add(Marker m) { markers_.push_back(std::move(m)); }
  void add(Point p) { points_.push_back(std::move(p)); }
  /// Axis ranges; by default they cover everything drawn (the y range with a 5 % margin).
  void x_range(double lo, double hi) { x_lo_ = lo, x_hi_ = hi, x_set_ = true; }
  void y_range(double lo, double hi) { y_lo_ = lo, y_hi_ = hi, y_set_ = true; }
  /// The same scale on both axes (a map): the shorter range is widened about its middle.
  void equal_aspect() { equal_aspect_ = true; }
  /// A note written inside the plot area (e.g. "not judged during the sortie").
  void note(std::string text) { note_ = std::move(text); }
  /// The chart as an <svg> element of the given size in CSS pixels; `id` becomes its id.
  std::string render(const std::string& id, int width = 900, int height = 240) const;

 private:
  std::string title_, x_label_, y_label_, note_;
  std::vector<Span> spans_;
  std::vector<Band> bands_;
  std::vector<Line> lines_;
  std::vector<HLine> hlines_;
  std::vector<Marker> markers_;
  std::vector<Point> points_;
  double x_lo_ = 0.0, x_hi_ = 1.0, y_lo_ = 0.0, y_hi_ = 1.0;
  bool x_set_ = false, y_set_ = false, equal_aspect_ = false;
};

/// Thins a series for drawing: per bucket of (x_hi - x_lo) / buckets keeps the first, the
/// smallest and the largest value in time order (a line keeps its envelope); NaN gaps are kept.
void thin_line(const std::vector<double>& x, const std::vector<double>& y, double x_lo, double x_hi,
               std::size_t buckets, std::vector<double>& out_x, std::vector<double>& out_y);
/// Thins a band: per bucket the lowest lo and highest hi at the bucket's first and last x.
void thin_band(const std::vector<double>& x, const std::vector<double>& lo, const std::vector<double>& hi,
               double x_lo, double x_hi, std::size_t buckets, Band& out);

}  // namespace calmon::svg
