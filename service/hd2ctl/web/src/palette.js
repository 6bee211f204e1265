// The colours of the three kinds of trace; the 3D viewer uses the same (viewer/scene.py).
export const REAL = "#1f77b4";
export const IDENT = "#ff7f0e";
export const REF = "#2ca02c";
export const SECOND = "#9467bd"; // a second quantity on the same chart
export const THIRD = "#d62728";
export const FOURTH = "#8c564b";
export const GREY = "#7f7f7f";
