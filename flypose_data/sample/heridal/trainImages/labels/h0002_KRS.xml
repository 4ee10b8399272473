<annotation>
  <filename>h0002_KRS.JPG</filename>
  <size><width>320</width><height>240</height><depth>3</depth></size>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>23</xmin><ymin>70</ymin><xmax>332</xmax><ymax>83</ymax></bndbox></object>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>105</xmin><ymin>24</ymin><xmax>114</xmax><ymax>46</ymax></bndbox></object>
  <object><name>human</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>42</xmin><ymin>44</ymin><xmax>48</xmax><ymax>56</ymax></bndbox></object>
</annotation>
